"""Timing study (paper Sec. 6.3): the cost of one safety check and of one online update.

The paper solved its MILP in Pyomo with Gurobi (i7-10700): 0.20 s per check, about 2 s per online
update (10 tuples, 10 MILPs), against a sampling time of 6 s. Here each check of
:mod:`controllers.safety` — nominal, closed form, the paper's MILP
kept persistent, the MILP rebuilt every check (what a straightforward Pyomo script does), and the
sound check — is timed on the same seeded states uniform in ``R_r`` and inputs uniform in ``U``
(the cost does not depend on the agent), one row per call as online — plus the fast variants:
the closed form on the hybrid linearization (FMU step + C sensitivity) and the MILP
warm-started from the closed form; an *update* is one call on
``n_tuples`` rows at one state (the supervisor checks its tuples in one batch).

Outputs in ``<out>/timing/<preset>/``: ``results.json`` (median, p95, max per check and per
update, the paper's values, the MILP-vs-closed-form agreement on every timed case),
``timing.csv`` (every measurement), ``timing.png`` (distributions on a log axis with the paper's
values and the sampling time), ``config.json``.

**Any plant.** ``plant`` (``--plant``, ``--fmu``, ``--param``, ``--binding``) times the checks
of that plant, on its spec, its RCIS and its model (:func:`controllers.safety.make_check`).
The paper's CSTR (any parameters) times the list above, fast paths included. Another plant has no
C model (the CSTR's fast paths): its closed form runs on FMU differences, and its row
``closed-form-casadi`` times the
closed form on the CasADi model's variational equation instead, and its sound check is the numpy
backend on the definition's derived bounds (milliseconds, against microseconds for the CSTR's
C code); a set file of another plant is refused.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controllers.safety import make_check, timing_variants
from plantsim.config import ConfigError, to_dict
from plantsim.io import seal, write_csv_atomic, write_json_atomic
from plantsim.plant_config import PlantConfig, ResolvedPlant, resolve_plant
from studies.common import (
    check_study_basics,
)
from studies.online_robust import _load_rcis
from studies.paper import paper_values
from studies.study import Study

__all__ = ["Timing", "PAPER", "TimingConfig", "main"]

STUDY = "timing"
PAPER = paper_values({
    "seconds_per_milp": "timing.milp",
    "seconds_per_update": "timing.update",
    "sampling_time_seconds": "timing.dt",
})  # fmt: skip
"""Paper Sec. 6.3 (Pyomo + Gurobi, Intel i7-10700), from :data:`studies.paper.PAPER`."""


def kinds_for(plant: ResolvedPlant) -> tuple[tuple[str, str, dict[str, Any]], ...]:
    """The checks timed for ``plant``, ``(name, check, options of make_check)``: every
    registered check's timing rows that apply to it (:func:`controllers.safety.timing_variants`).
    For the paper's CSTR: the online study's checks (closed form and MILP on their default
    linearization, the CSTR's C model; the persistent MILP warm-started from the closed form),
    the closed form on the hybrid linearization (FMU step + C sensitivity) and on FMU central
    differences, the MILP started cold and rebuilt per check. For another plant: the closed form
    and MILP on FMU central differences (their default there) and, in the place of the hybrid
    linearization (the CSTR's C sensitivity), the closed form on the CasADi variational
    equation."""
    return timing_variants(plant)


@dataclass(frozen=True)
class TimingConfig:
    """The timing study; presets in ``studies/presets/timing/``."""

    preset: str = "default"
    """Name of the result folder ``<out>/timing/<preset>``."""
    samples: int = 500
    """Single-row checks timed per kind (seeded states in R_r, inputs in U)."""
    updates: int = 100
    """Updates timed per kind (``n_tuples`` rows at one state)."""
    n_tuples: int = 10
    """Tuples per update (paper Sec. 6.3: 10)."""
    seed: int = 3
    """Seed of the states and inputs."""
    set_file: str = "results/sets/rcis.json"
    """The RCIS set file."""
    out: str = "results"
    """Results root."""
    plant: PlantConfig = field(default_factory=PlantConfig)
    """The plant whose checks are timed (the paper's CSTR by default)."""

    def __post_init__(self) -> None:
        check_study_basics(self.preset, 1, self.seed, 0)
        for name in ("samples", "updates", "n_tuples"):
            if getattr(self, name) < 1:
                raise ConfigError(f"TimingConfig.{name} must be >= 1, got {getattr(self, name)}")

    @property
    def folder(self) -> Path:
        """Where this study's results go."""
        return Path(self.out) / STUDY / self.preset


def _stats(t: list[float]) -> dict[str, float]:
    a = np.asarray(t)
    return {
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
        "n": len(t),
    }


def main(config: TimingConfig | None = None) -> Path:
    """Time every check; returns the results folder."""
    from plantsim.progress import progress

    cfg = config or TimingConfig()
    rp = resolve_plant(cfg.plant)
    spec = rp.spec
    rcis = _load_rcis(cfg.set_file, rp)  # the RCIS of this plant, before any work
    Rr = rcis.polytope
    kinds = kinds_for(rp)
    folder = cfg.folder
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "config.json", to_dict(cfg))
    rng = np.random.default_rng(cfg.seed)
    xs = Rr.sample(rng, cfg.samples)
    us = spec.U.sample(rng, cfg.samples)
    xu = Rr.sample(rng, cfg.updates)
    uu = spec.U.sample(rng, cfg.updates * cfg.n_tuples).reshape(cfg.updates, cfg.n_tuples, -1)
    rows: list[list[Any]] = []
    summary: dict[str, Any] = {}
    margins: dict[str, np.ndarray] = {}
    safe: dict[str, np.ndarray] = {}  # each check's own decisions on the timed rows
    described: dict[str, Any] = {}
    bar = progress(total=len(kinds) * (cfg.samples + cfg.updates), desc=STUDY, mininterval=1.0)
    for name, kind, options in kinds:
        check = make_check(kind, Rr, plant=rp, **options)
        described[name] = _describe(check)
        check.check(xs[0], us[0])  # warm-up: imports, first solver set-up
        one, m, ok = [], [], []
        for i in range(cfg.samples):
            t0 = time.perf_counter()
            v = check.check(xs[i], us[i])
            one.append(time.perf_counter() - t0)
            m.append(float(v.margin[0]))
            ok.append(bool(v.safe[0]))
            rows.append([name, "check", i, one[-1]])
            bar.update(1)
        upd = []
        for i in range(cfg.updates):
            xb = np.broadcast_to(xu[i], (cfg.n_tuples, spec.n_x))
            t0 = time.perf_counter()
            check.check(xb, uu[i])
            upd.append(time.perf_counter() - t0)
            rows.append([name, "update", i, upd[-1]])
            bar.update(1)
        margins[name] = np.asarray(m)
        safe[name] = np.asarray(ok)
        summary[name] = {"check": _stats(one), "update": _stats(upd)}
    bar.close()
    ref = margins["closed-form"]
    fast = kinds[2][0]  # closed-form-hybrid (CSTR) or closed-form-casadi
    others = [k for k, _, _ in kinds if k.startswith("closed-form-")]
    for name in (*others, "milp", "milp-cold", "milp-rebuilt"):
        diff = np.abs(margins[name] - ref)
        tol = 1e-9  # same decisions: margins on the same side of each check's tolerance
        summary[name]["max_abs_margin_diff_vs_closed_form"] = float(diff.max())
        summary[name]["decisions_differ"] = int(np.sum((margins[name] >= tol) != (ref >= tol)))
    for name in summary:  # how often a check accepts what the sound check rejects
        summary[name]["accepted_where_sound_rejects"] = int(np.sum(safe[name] & ~safe["sound"]))
        summary[name]["accepted"] = int(safe[name].sum())
    med = {k: v["check"]["median"] for k, v in summary.items()}
    results = {
        "study": STUDY,
        "plant": rp.provenance(),
        "config": to_dict(cfg),
        "set_file": cfg.set_file,
        "checks": summary,
        "ratios": {
            "paper_milp_over_closed_form": PAPER["seconds_per_milp"] / med["closed-form"],
            "paper_milp_over_milp": PAPER["seconds_per_milp"] / med["milp"],
            "milp_rebuilt_over_persistent": med["milp-rebuilt"] / med["milp"],
            "milp_rebuilt_over_cold": med["milp-rebuilt"] / med["milp-cold"],
            f"closed_form_over_{fast.removeprefix('closed-form-')}": (
                med["closed-form"] / med[fast]
            ),
        },
        "check_descriptions": described,
        "paper": PAPER,
        "machine": {"cores": _cores()},
    }
    write_csv_atomic(folder / "timing.csv", ["check", "kind", "i", "seconds"], rows)
    write_json_atomic(folder / "results.json", seal(results))
    _plot(folder, summary, rows, cfg)
    _print(results, cfg)
    return folder


def _cores() -> int:
    import os

    return os.cpu_count() or 1


def _plot(folder: Path, summary: dict[str, Any], rows: list[list[Any]], cfg: TimingConfig) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from plantsim.io import save_figure_atomic
    from studies.plots import COLORS

    names = list(summary)
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.8), sharey=True)
    for ax, what, paper, title in (
        (axes[0], "check", PAPER["seconds_per_milp"], "one check"),
        (axes[1], "update", PAPER["seconds_per_update"], f"one update ({cfg.n_tuples} tuples)"),
    ):
        data = [[r[3] for r in rows if r[0] == n and r[1] == what] for n in names]
        ax.boxplot(data, whis=(5, 95), showfliers=True, flierprops={"ms": 2})
        ax.set_xticks(range(1, len(names) + 1), names, rotation=25, ha="right", fontsize=8)
        ax.set_yscale("log")
        ax.axhline(paper, color=COLORS["paper"], lw=1.2, label=f"paper MILP ({paper:g} s, Gurobi)")
        ax.axhline(PAPER["sampling_time_seconds"], color="C3", lw=1.2, ls="--",
                   label="sampling time 6 s")  # fmt: skip
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7, loc="center left")
    axes[0].set_ylabel("wall time (s), box 25-75%, whiskers 5-95%")
    fig.suptitle(f"Cost of the safety checks (paper Sec. 6.3; {cfg.preset} preset, one core)")
    fig.tight_layout()
    save_figure_atomic(fig, folder / "timing.png", dpi=150)
    plt.close(fig)


def _print(results: dict[str, Any], cfg: TimingConfig) -> None:
    print(f"\nTiming of the safety checks ({cfg.preset}), in ms")
    print(f"{'':<20}{'one check':^26}{'one update':^28}")
    print(
        f"{'check':<20}{'median':>10}{'p95':>8}{'max':>8}{'median':>12}{'p95':>8}{'max':>8}"
        f"{'accepted':>10}{'sound rejects':>15}"
    )
    for name, v in results["checks"].items():
        c, u = v["check"], v["update"]
        print(
            f"{name:<20}{1e3 * c['median']:>10.3f}{1e3 * c['p95']:>8.3f}{1e3 * c['max']:>8.2f}"
            f"{1e3 * u['median']:>12.3f}{1e3 * u['p95']:>8.3f}{1e3 * u['max']:>8.2f}"
            f"{v['accepted']:>10}{v['accepted_where_sound_rejects']:>15}"
        )
    print(
        "accepted: of the timed (x, u), those the check calls safe; sound rejects: of them, "
        "those the sound check does not"
    )
    print("paper (Pyomo + Gurobi): 200 ms per MILP, ~2,000 ms per update; sampling time 6,000 ms")
    m = results["checks"]["milp"]
    print(
        "MILP vs closed form: max |margin difference| "
        f"{m['max_abs_margin_diff_vs_closed_form']:.1e}, decisions that differ: "
        f"{m['decisions_differ']}"
    )
    print(f"results: {cfg.folder}", file=sys.stderr)


def _describe(check: Any) -> dict[str, Any]:
    d = dict(check.describe())
    d.pop("region", None)
    return d


class Timing(Study):
    """The timing study on the command line: plantsim study timing."""

    name = STUDY
    help = "cost of each safety check and update (Sec. 6.3)"
    order = 5
    config = TimingConfig
    presets = "timing"
    title = "Time usage (Sec. 6.3)"
    exclusive = True  # it measures wall times: no stage beside it
    set_file = "rcis"
    report = "studies.report.sections:TIMING"

    def run(self, config: TimingConfig) -> Path:
        return main(config)
