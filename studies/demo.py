"""The demo: the saturated LQR on the FMU plant from a handful of initial states inside X.

The plant is ``config.plant`` (the paper's CSTR by default; ``plantsim demo --plant NAME
[--fmu PATH] [--param NAME=VALUE]``). The LQR is designed on the model of that same plant — its
parameters are the FMU's own — and ``results.json`` records the plant (name, FMU and SHA-256,
parameters, model hash).

``main(DemoConfig()) -> Path`` writes, under ``config.out``:
``config.json`` (the exact configuration), ``results.json`` (a summary per run, the controller
and the runs' input movement and settling, :mod:`controllers.movement`),
``trajectories.csv`` (long format), ``trajectories.npz`` and the figures ``state_space.png`` (the
plane of the first two states; not for a one-state plant) and ``time_series.png``. Run it as
``plantsim demo``.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controllers.lqr import LQRConfig
from plantsim.config import ConfigError, to_dict
from plantsim.io import seal, write_json_atomic
from plantsim.plant_config import PlantConfig, resolve_plant

if TYPE_CHECKING:
    from controllers.closed_loop import Trajectory
    from plantsim.spec import PlantSpec

__all__ = ["DemoConfig", "main"]


@dataclass(frozen=True)
class DemoConfig:
    """Settings of the LQR demo.

    Attributes:
        initial_states: initial states, each inside the plant's X (CSTR: ``(c_A (mol/L),
            T (K))``); empty: the plant's defaults (:func:`default_initial_states`).
        steps: sampling periods per run (CSTR: dt = 0.1 min, so 50 steps = 5 min).
        lqr: weights and operating point of the LQR; None: the plant's defaults
            (:func:`controllers.lqr.default_lqr_config`).
        plant: the plant (FMU and model alike).
        out: folder for the results.
    """

    initial_states: tuple[tuple[float, ...], ...] = ()
    steps: int = 50
    lqr: LQRConfig | None = None
    plant: PlantConfig = field(default_factory=PlantConfig)
    out: str = "results/demo"

    def __post_init__(self) -> None:
        from plantsim.plants import get_plant

        spec = get_plant(self.plant.name).spec
        for x0 in self.initial_states:
            xa = np.asarray(x0, dtype=np.float64)
            if xa.shape != (spec.n_x,) or not spec.X.contains(xa):
                box = ", ".join(
                    f"{n} in [{lo}, {hi}]"
                    for n, lo, hi in zip(spec.state_names, spec.X.low, spec.X.high, strict=True)
                )
                raise ConfigError(f"DemoConfig.initial_states: {x0} is outside X = {box}")
        if self.steps < 1:
            raise ConfigError(f"DemoConfig.steps must be at least 1, got {self.steps}")


def default_initial_states(plant: Any) -> tuple[tuple[float, ...], ...]:
    """The demo's initial states of a plant (a :class:`~plantsim.plants.PlantDefinition`, or a
    spec: the registered definition of that name): its ``defaults.initial_states``, else X's
    centre and four points towards its corners (30% of the way)."""
    from plantsim.plants import definition_for

    defn = definition_for(plant)
    spec = defn.spec if defn is not None else plant
    if defn is not None and defn.defaults.initial_states:
        return defn.defaults.initial_states
    c, h = spec.X.center, 0.5 * spec.X.width
    signs = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=np.float64)
    pts = [c] + [c + 0.6 * h * np.resize(sg, spec.n_x) for sg in signs]
    return tuple(tuple(float(v) for v in p) for p in pts)


def main(config: DemoConfig | None = None) -> Path:
    """Run the demo and return the results folder."""
    cfg = config or DemoConfig()
    out = Path(cfg.out)
    write_json_atomic(out / "config.json", to_dict(cfg))
    rp = resolve_plant(cfg.plant)
    spec = rp.spec
    model = rp.model()
    from controllers.closed_loop import (
        run_closed_loop,
        save_trajectories_csv,
        save_trajectories_npz,
    )
    from controllers.lqr import LQRController, default_lqr_config
    from controllers.movement import movement_of
    from studies.plots import plot_state_space, plot_time_series

    lqr = LQRController(model, cfg.lqr or default_lqr_config(rp.definition))
    if not spec.X.contains(lqr.x_s):
        raise ConfigError(
            f"the LQR's operating point {lqr.x_s.tolist()} is outside X; set lqr.operating_point"
        )
    plant = rp.plant()
    starts = cfg.initial_states or default_initial_states(rp.definition)
    runs: list[Trajectory] = [run_closed_loop(plant, lqr, x0, cfg.steps) for x0 in starts]
    what = rp.definition.defaults.title or rp.name
    save_trajectories_csv(out / "trajectories.csv", runs)
    save_trajectories_npz(out / "trajectories.npz", runs)
    if spec.n_x >= 2:  # the plane of the first two states (a one-state plant: time series only)
        plot_state_space(
            runs,
            out / "state_space.png",
            steady_state=lqr.x_s,
            title=f"Saturated LQR on the {what} FMU",
        )
    plot_time_series(runs, out / "time_series.png", title=f"Saturated LQR on the {what} FMU")
    results = {
        "plant": rp.provenance(),
        "controller": {
            "type": "saturated discrete LQR (python-control dlqr on the CasADi one-step map)",
            "x_s": lqr.x_s.tolist(),
            "u_s": lqr.u_s.tolist(),
            "K": lqr.K.tolist(),
            "closed_loop_pole_moduli": np.abs(lqr.closed_loop_poles).tolist(),
        },
        "runs": [tr.summary() for tr in runs],
        "all_stayed_in_X": all(not tr.summary()["left_X"] for tr in runs),
        "movement": movement_of(runs).summary(spec) if cfg.steps >= 2 else None,
    }
    write_json_atomic(out / "results.json", seal(results))
    _print_table(runs, out, what, spec)
    return out


def _print_table(runs: list[Trajectory], out: Path, what: str, spec: PlantSpec) -> None:
    names = ", ".join(spec.state_names)
    print(f"LQR demo on the {what} FMU: {len(runs)} runs of {runs[0].steps} steps")
    print(f"{'run':>3}  {f'x0 ({names})':>18}  {f'final ({names})':>20}  {'stayed in X':>11}")
    for i, tr in enumerate(runs):
        s = tr.summary()
        x0 = "(" + ", ".join(f"{v:.3f}" for v in s["x0"]) + ")"
        xf = "(" + ", ".join(f"{v:.4f}" for v in s["x_final"]) + ")"
        print(f"{i:>3}  {x0:>18}  {xf:>20}  {'yes' if not s['left_X'] else 'NO':>11}")
    print(f"results written to {out}/ (results.json, trajectories.csv, *.png)")


# -- command line ---------------------------------------------------------------------------------
def _command(args: argparse.Namespace) -> int:
    from plantsim.config import from_dict, to_dict
    from studies.common import config_from_file, merged, plant_from_args
    from studies.flags import overrides

    cfg = config_from_file(DemoConfig, args.config) if args.config else DemoConfig()
    given = overrides(args, args.flag_names)
    plant = plant_from_args(args, cfg.plant)
    changes: dict[str, Any] = {"plant": to_dict(plant)}
    if plant.name != cfg.plant.name:
        changes["initial_states"] = []  # the other plant's defaults
        changes["lqr"] = None
    if "out" not in given and not plant.is_default and not args.config:
        changes["out"] = str(plant.results_root() / "demo")
    main(from_dict(DemoConfig, merged(merged(to_dict(cfg), changes), given)))
    return 0


def add_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``demo`` (its settings derived from :class:`DemoConfig`) on ``subparsers``."""
    from studies.common import add_config_arg, add_plant_args
    from studies.flags import add_config_flags

    p = subparsers.add_parser(
        "demo", help="saturated LQR on a plant's FMU from a few initial states"
    )
    add_config_arg(p)
    add_plant_args(p)
    names = add_config_flags(p, DemoConfig, skip=("plant",), title="settings")
    p.set_defaults(func=_command, flag_names=names)
    return p
