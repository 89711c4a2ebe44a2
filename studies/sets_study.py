"""The invariant-set study: a plant's CIS and RCIS, certified polytopes, the economic optimum.

The plant is ``config.plant`` (a :class:`~plantsim.plant_config.PlantConfig`: the paper's CSTR by
default; ``--plant``, ``--fmu`` and ``--param`` on the command line). The set model takes the
parameters of the FMU that plays the plant (its start values, plus the overrides), so a set is
always computed for the plant the studies will run; every set file records that plant
(``metadata["plant"]``: name, FMU path and SHA-256, parameters, model hash). The economic steady
state is reported for a plant whose ``PlantDefaults.economic_optimum`` gives it (the CSTR's: paper
Sec. 6.5, compared with the paper's value); for other plants it is not computed.

``main(SetsStudyConfig()) -> Path`` writes, under ``config.out`` (default ``results/sets``):

* ``cis.json`` (+ ``cis.npz``) and, with ``robust``, ``rcis.json`` (+ ``rcis.npz``): the certified
  polytope ``A, b``, the grid, the input grid, the backup table (in the ``.npz``, checksummed),
  the model parameters, ``dt``, ``W``, statistics and hashes (:mod:`plantsim.invariance`);
* ``steady_state.json``: the economic steady state over each set (paper eq. (ss_opt));
* ``sets.png``: constraints, cells, outer approximations, polytopes, the steady-state curve and
  the optimum (paper Figs. 3 and 7);
* ``config.json`` (the exact configuration) and ``summary.json`` (every measured number;
  ``warnings``: a polytope that keeps less than half of its cells).

A set file whose hash matches the current configuration is reused; a missing, corrupt, partial or
mismatched one is recomputed (the reason is recorded in ``summary.json``), never silently reused.
On the command line::

    plantsim sets compute [--robust] [--preset quick|default|paper] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from plantsim.config import from_dict, to_dict
from plantsim.invariance import (
    CISConfig,
    FitConfig,
    InvariantSet,
    SetMismatchError,
    compute_invariant_set,
    config_hash,
    load_invariant_set,
    load_set,
    model_hash,
)
from plantsim.io import CorruptFileError, save_figure_atomic, seal, write_json_atomic
from plantsim.plant_config import PlantConfig, resolve_plant
from plantsim.sets import Polytope
from studies.common import (
    PRESETS,
    add_config_arg,
    add_plant_args,
    check_preset,
    config_from_file,
    merged,
    plant_from_args,
)
from studies.common import load_preset as _load_preset
from studies.paper import PAPER

__all__ = ["PRESETS", "SetsStudyConfig", "add_cli", "load_preset", "load_set", "main"]

PAPER_STEADY_STATE = {k: list(v) for k, v in PAPER["steady_state"].value.items()}
"""Paper Sec. 6.5: the optimum of eq. (ss_opt), from :data:`studies.paper.PAPER`."""


@dataclass(frozen=True)
class SetsStudyConfig:
    """The invariant-set study; presets in ``studies/presets/sets/``."""

    preset: str = "default"
    """Preset name (recorded in the results)."""
    cis: CISConfig = field(default_factory=CISConfig)
    """Grid, inputs and margins of the cell computation."""
    fit: FitConfig = field(default_factory=FitConfig)
    """How the certified polytope is fitted."""
    robust: bool = False
    """Also compute the RCIS for ``|w| <= W`` (paper Sec. 6); it is fitted inside the CIS."""
    plant: PlantConfig = field(default_factory=PlantConfig)
    """The plant (registered name, FMU, parameter overrides); the paper's CSTR by default."""
    out: str = "results/sets"
    """Output folder."""
    figure: bool = True
    """Draw ``sets.png``."""
    progress: bool = False
    """Show tqdm progress bars."""

    def __post_init__(self) -> None:
        check_preset(self.preset, custom=True)


def load_preset(preset: str) -> SetsStudyConfig:
    """The config of ``studies/presets/sets/<preset>.json``."""
    return _load_preset(SetsStudyConfig, "sets", preset)


def _get_or_compute(
    path: Path,
    model: Any,
    cfg: SetsStudyConfig,
    *,
    robust: bool,
    contained_in: Polytope | None,
    plant_provenance: dict[str, Any],
) -> tuple[InvariantSet, dict[str, Any]]:
    mhash = model_hash(model.spec, model.to_dict(), robust)
    extra = {"contained_in": contained_in.to_dict() if contained_in is not None else None}
    chash = config_hash(mhash, cfg.cis, cfg.fit, extra)
    status: dict[str, Any] = {"file": str(path), "config_hash": chash}
    if path.exists():
        try:
            old = load_invariant_set(
                path, expected_spec=model.spec, expected_model=model.to_dict(), robust=robust
            )
            if old.metadata.get("config_hash") == chash:
                status["status"] = "reused"
                return old, status
            status["recompute_reason"] = "computed with other settings (config hash differs)"
        except (CorruptFileError, SetMismatchError, FileNotFoundError) as e:
            status["recompute_reason"] = f"{type(e).__name__}: {e}"
        print(f"sets: recomputing {path.name}: {status['recompute_reason']}")
    t0 = time.perf_counter()
    s = compute_invariant_set(
        model, cfg.cis, cfg.fit, robust=robust, contained_in=contained_in, progress=cfg.progress
    )
    s.metadata["config_hash"] = chash
    s.metadata["plant"] = plant_provenance
    s.metadata["preset"] = cfg.preset
    s.save(path)
    status["status"] = "computed"
    status["seconds"] = time.perf_counter() - t0
    return s, status


def _steady_state(s: InvariantSet, definition: Any) -> dict[str, Any]:
    """The plant's economic optimum over ``s`` (``PlantDefaults.economic_optimum``), and its
    distance from the published one (``PlantDefaults.reference_optimum``) if there is one."""
    d = definition.defaults
    ss = d.economic_optimum(s.polytope, definition)
    out: dict[str, Any] = {
        "x": ss.x.tolist(),
        "u": ss.u.tolist(),
        "objective": ss.objective,
        "residual": ss.residual,
        "max_violation": ss.max_violation,
    }
    ref = d.reference_optimum
    if ref:
        out["paper"] = ref
        out["abs_error_x"] = (np.abs(ss.x - ref["x"])).tolist()
        out["abs_error_u"] = (np.abs(ss.u - ref["u"])).tolist()
    return out


LOW_RETENTION = 0.5
"""A certified polytope that keeps less than this share of its inner cells' area is a warning
(``summary.json``'s ``warnings``, a line of ``plantsim sets compute``, the report's sets rows);
so is an adaptive fit short of its ``min_retention``."""


def _retention_warning(name: str, stats: dict[str, Any]) -> str:
    """The warning for a set whose polytope keeps less than :data:`LOW_RETENTION` of its cells
    or, fitted adaptively, less than ``FitConfig.min_retention`` (empty otherwise)."""
    frac = float(stats["polytope_fraction_of_inner"])
    if frac >= LOW_RETENTION:
        return f"{name.upper()}: {stats['fit_note']}" if stats.get("fit_note") else ""
    note = stats.get("fit_note") or (
        "use a finer grid (--cis.n-cells), more facet directions (--fit.n-directions) or the "
        "adaptive fit (--fit.adaptive)"
    )
    return (
        f"{name.upper()}: the certified polytope keeps only {100 * frac:.1f}% of the cells "
        f"(below {100 * LOW_RETENTION:.0f}%); {note}"
    )


def main(config: SetsStudyConfig | None = None) -> Path:
    """Compute (or reuse) the CIS and, if ``config.robust``, the RCIS; write results; return the
    output folder."""
    cfg = config or SetsStudyConfig()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "config.json", to_dict(cfg))
    plant = resolve_plant(cfg.plant)
    model = plant.enclosure_model()
    summary: dict[str, Any] = {"preset": cfg.preset, "plant": plant.provenance(), "sets": {}}
    defn = plant.definition
    if defn.defaults.economic_optimum is None:
        summary["steady_state_note"] = (
            f"plant {plant.name!r} gives no economic optimum (PlantDefaults.economic_optimum)"
        )
    prov = plant.provenance()
    cis, st = _get_or_compute(
        out / "cis.json", model, cfg, robust=False, contained_in=None, plant_provenance=prov
    )
    summary["sets"]["cis"] = {**st, "stats": cis.metadata["stats"]}
    sets = {"cis": cis}
    if cfg.robust:
        rcis, st = _get_or_compute(
            out / "rcis.json", model, cfg, robust=True, contained_in=cis.polytope,
            plant_provenance=prov,
        )  # fmt: skip
        summary["sets"]["rcis"] = {**st, "stats": rcis.metadata["stats"]}
        sets["rcis"] = rcis
    steady = (
        {name: _steady_state(s, defn) for name, s in sets.items()}
        if defn.defaults.economic_optimum is not None
        else {}
    )
    summary["warnings"] = []
    for name, s in summary["sets"].items():
        warning = _retention_warning(name, s["stats"])
        if warning:
            s["warning"] = warning
            summary["warnings"].append(warning)
    write_json_atomic(out / "steady_state.json", steady)
    summary["steady_state"] = steady
    if "rcis" in sets:
        V = sets["rcis"].polytope.vertices()
        summary["rcis_inside_cis"] = bool(np.all(cis.polytope.contains(V, tol=1e-9)))
    if cfg.figure:
        fig = plot_sets(sets, steady, defn)
        save_figure_atomic(fig, out / "sets.png", dpi=150, bbox_inches="tight")
        import matplotlib.pyplot as plt

        plt.close(fig)
        summary["figure"] = str(out / "sets.png")
    write_json_atomic(out / "summary.json", seal(summary))
    return out


# ---------------------------------------------------------------------------------------------
# Figure (paper Figs. 3 and 7)
# ---------------------------------------------------------------------------------------------
def plot_sets(sets: dict[str, InvariantSet], steady: dict[str, Any], definition: Any = None) -> Any:
    """Constraints, cells, outer approximations, polytopes and, where the plant's
    :class:`~plantsim.plants.PlantDefaults` give them (``definition``: the plant with the
    parameters in use), the steady-state curve and the economic optimum (``steady``)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    cis = sets["cis"]
    X = cis.spec.X
    n_panels = 2 if "rcis" in sets else 1
    fig, axes = plt.subplots(1, n_panels, figsize=(8.0 * n_panels, 6.8), squeeze=False)
    extent = (X.low[0], X.high[0], X.low[1], X.high[1])
    T = np.linspace(X.low[1] - 2.0, X.high[1] + 2.0, 200)
    curve = definition.defaults.steady_state_curve if definition is not None else None
    cA_ss = curve(T, definition) if curve is not None else None
    spec = cis.spec
    from studies.plots import axis_label

    names_units = zip(spec.state_names, spec.state_units, strict=True)
    xlabel, ylabel = (axis_label(n, u) for n, u in names_units)
    title = definition.defaults.title if definition is not None else ""
    plant_name = f"the {title}" if title else spec.name
    from studies.plots import SET_STYLES as styles

    def draw(ax: Any, names: list[str], title: str) -> None:
        handles = []
        for name in names:
            s, st = sets[name], styles[name]
            if s.outer is not None:
                ax.contour(
                    np.linspace(X.low[0], X.high[0], s.outer.shape[0]),
                    np.linspace(X.low[1], X.high[1], s.outer.shape[1]),
                    s.outer.T.astype(float),
                    levels=[0.5],
                    colors=[st["line"]],
                    linestyles=":",
                    linewidths=1.4,
                )
                handles.append(
                    Line2D(
                        [],
                        [],
                        color=st["line"],
                        ls=":",
                        label=f"{st['label']} outer approx. (cells not proven unsafe)",
                    )
                )
            ax.imshow(
                np.ma.masked_where(~s.inner.T, s.inner.T.astype(float)),
                origin="lower",
                extent=extent,
                aspect="auto",
                cmap=ListedColormap([st["fill"]]),
                alpha=0.85,
                interpolation="nearest",
            )
            handles.append(Patch(color=st["fill"], label=f"{st['label']} cells (inner)"))
            V = s.polytope.vertices()
            V = np.vstack([V, V[:1]])
            frac = s.metadata["stats"]["polytope_fraction_of_inner"]
            ax.plot(V[:, 0], V[:, 1], color=st["line"], lw=2.0)
            handles.append(
                Line2D(
                    [],
                    [],
                    color=st["line"],
                    lw=2.0,
                    label=f"certified {st['label']} polytope ({100 * frac:.0f}% of cells)",
                )
            )
        ax.add_patch(
            plt.Rectangle((X.low[0], X.low[1]), X.width[0], X.width[1], fill=False, ec="k", lw=1.8)
        )
        handles.append(Patch(fill=False, ec="k", lw=1.8, label="physical constraints X"))
        if cA_ss is not None:
            ax.plot(cA_ss, T, "k--", lw=1.2)
            handles.append(Line2D([], [], color="k", ls="--", label="steady states (w = 0)"))
        for name, marker in zip(names, ("*", "P"), strict=False):
            if name not in steady:
                continue
            ss = steady[name]
            kw = {"marker": marker, "color": "gold", "mec": "k", "ls": "none"}
            ax.plot(*ss["x"], ms=15, **kw)
            label = (
                f"economic optimum over {styles[name]['label']}: "
                f"({ss['x'][0]:.3f}, {ss['x'][1]:.2f}), $T_c$ = {ss['u'][0]:.2f}"
            )
            handles.append(Line2D([], [], ms=12, label=label, **kw))
        ax.set_xlim(X.low[0] - 0.03 * X.width[0], X.high[0] + 0.03 * X.width[0])
        ax.set_ylim(X.low[1] - 0.04 * X.width[1], X.high[1] + 0.04 * X.width[1])
        ax.set_xlabel(xlabel, fontsize=12)
        ax.set_ylabel(ylabel, fontsize=12)
        ax.set_title(title, fontsize=12)
        ax.tick_params(labelsize=11)
        ax.legend(
            handles=handles,
            loc="upper center",
            bbox_to_anchor=(0.5, -0.13),
            ncol=2,
            fontsize=8.5,
            frameon=False,
        )

    draw(axes[0, 0], ["cis"], f"CIS of {plant_name} (paper Fig. 3), $\\Delta t$ = {spec.dt:g} min")
    if n_panels == 2:
        w_bar = ", ".join(f"{v:g}" for v in spec.W.high)
        draw(axes[0, 1], ["cis", "rcis"], f"CIS and RCIS, $|w| \\leq [{w_bar}]$ (paper Fig. 7)")
    fig.tight_layout(w_pad=3.0)
    return fig


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------
def plant_set_settings(cfg: SetsStudyConfig, plant: PlantConfig) -> dict[str, Any]:
    """``cis`` / ``fit`` of ``cfg`` with what ``plant``'s definition needs on top of a preset
    (:attr:`plantsim.plants.PlantDefinition.set_settings`), as ``replace`` arguments. A plant
    without its own ``fit`` settings gets the adaptive fit (``FitConfig.adaptive``), starting
    from the preset's number of directions."""
    from plantsim.plants import get_plant

    extra = get_plant(plant.name).set_settings
    out: dict[str, Any] = {}
    if extra.get("cis"):
        out["cis"] = from_dict(CISConfig, {**to_dict(cfg.cis), **extra["cis"]})
    fit = extra.get("fit") or {"adaptive": True}
    out["fit"] = from_dict(FitConfig, {**to_dict(cfg.fit), **fit})
    return out


def _cli_compute(args: argparse.Namespace) -> int:
    from studies.flags import overrides

    preset = args.preset or ("quick" if args.config else "default")
    cfg = (
        config_from_file(SetsStudyConfig, args.config, "sets", preset)
        if args.config
        else load_preset(preset)
    )
    given = overrides(args, args.flag_names)
    plant = plant_from_args(args, cfg.plant)
    changes: dict[str, Any] = {"progress": True, "plant": to_dict(plant)}
    changes.update({k: to_dict(v) for k, v in plant_set_settings(cfg, plant).items()})
    if "out" not in given and not plant.is_default:
        changes["out"] = str(plant.results_root() / "sets")
    cfg = from_dict(SetsStudyConfig, merged(merged(to_dict(cfg), changes), given))
    out = main(cfg)
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    for name, s in summary["sets"].items():
        st = s["stats"]
        print(
            f"{name}: {s['status']} -> {s['file']}; cells {100 * st['inner_fraction_of_X']:.1f}% "
            f"of X, polytope {100 * st['polytope_fraction_of_inner']:.1f}% of the cells"
        )
    for warning in summary["warnings"]:
        print(f"warning: {warning}")
    for name, ss in summary["steady_state"].items():
        print(f"economic steady state over the {name}: x = {ss['x']}, u = {ss['u']}")
    return 0


def add_cli(subparsers: Any) -> None:
    """Register ``sets compute [--robust] [--preset ...] [--out DIR] ...`` on ``subparsers``
    (its settings derived from :class:`SetsStudyConfig`)."""
    from studies.flags import add_config_flags

    sets = subparsers.add_parser("sets", help="invariant sets: CIS / RCIS of a plant")
    sub = sets.add_subparsers(dest="sets_command", metavar="ACTION", required=True)
    comp = sub.add_parser(
        "compute", help="compute (or reuse) the CIS [and RCIS], their polytopes and figure"
    )
    comp.add_argument(
        "--preset", choices=PRESETS, default=None, help="resolution preset (default: default)"
    )
    add_config_arg(comp)
    add_plant_args(comp)
    names = add_config_flags(
        comp, SetsStudyConfig, skip=("preset", "plant"), title="settings (default: the preset's)"
    )
    comp.set_defaults(func=_cli_compute, flag_names=names)
