"""The demo: the saturated LQR on the FMU plant from a handful of initial states inside X.

``main(DemoConfig()) -> Path`` writes, under ``config.out_dir``:
``config.json`` (the exact configuration), ``results.json`` (a summary per run and the controller),
``trajectories.csv`` (long format), ``trajectories.npz`` and the figures ``state_space.png`` and
``time_series.png``. Run it as ``plantsim demo``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers.lqr import LQRConfig, LQRController
from plantsim.config import ConfigError, to_dict
from plantsim.cstr import CSTR_SPEC, CSTRParameters
from plantsim.fmu_plant import cstr_plant
from plantsim.io import write_json_atomic
from plantsim.model import cstr_model
from studies.plots import plot_state_space, plot_time_series
from studies.runner import (
    Trajectory,
    run_closed_loop,
    save_trajectories_csv,
    save_trajectories_npz,
)

__all__ = ["DemoConfig", "main"]


@dataclass(frozen=True)
class DemoConfig:
    """Settings of the LQR demo.

    Attributes:
        initial_states: initial states ``(c_A (mol/L), T (K))``, each inside X.
        steps: sampling periods per run (dt = 0.1 min, so 50 steps = 5 min).
        lqr: weights and operating point of the LQR.
        params: CSTR parameters, shared by the FMU plant and the CasADi model.
        out_dir: folder for the results.
    """

    initial_states: tuple[tuple[float, float], ...] = (
        (0.30, 354.0),
        (0.45, 346.0),
        (0.65, 351.0),
        (0.25, 349.0),
        (0.70, 345.5),
    )
    steps: int = 50
    lqr: LQRConfig = field(default_factory=LQRConfig)
    params: CSTRParameters = field(default_factory=CSTRParameters)
    out_dir: str = "results/demo"

    def __post_init__(self) -> None:
        if not self.initial_states:
            raise ConfigError("DemoConfig.initial_states must list at least one state")
        for x0 in self.initial_states:
            if not CSTR_SPEC.X.contains(np.asarray(x0, dtype=np.float64)):
                raise ConfigError(
                    f"DemoConfig.initial_states: {x0} is outside X = "
                    f"cA in [{CSTR_SPEC.X.low[0]}, {CSTR_SPEC.X.high[0]}], "
                    f"T in [{CSTR_SPEC.X.low[1]}, {CSTR_SPEC.X.high[1]}]"
                )
        if self.steps < 1:
            raise ConfigError(f"DemoConfig.steps must be at least 1, got {self.steps}")


def main(config: DemoConfig | None = None) -> Path:
    """Run the demo and return the results folder."""
    cfg = config or DemoConfig()
    out = Path(cfg.out_dir)
    write_json_atomic(out / "config.json", to_dict(cfg))
    model = cstr_model(cfg.params)
    lqr = LQRController(model, cfg.lqr)
    plant = cstr_plant(cfg.params)
    runs: list[Trajectory] = [
        run_closed_loop(plant, lqr, x0, cfg.steps) for x0 in cfg.initial_states
    ]
    save_trajectories_csv(out / "trajectories.csv", runs)
    save_trajectories_npz(out / "trajectories.npz", runs)
    plot_state_space(
        runs,
        out / "state_space.png",
        steady_state=lqr.x_s,
        title="Saturated LQR on the CSTR FMU",
    )
    plot_time_series(runs, out / "time_series.png", title="Saturated LQR on the CSTR FMU")
    results = {
        "controller": {
            "type": "saturated discrete LQR (python-control dlqr on the CasADi one-step map)",
            "x_s": lqr.x_s.tolist(),
            "u_s": lqr.u_s.tolist(),
            "K": lqr.K.tolist(),
            "closed_loop_pole_moduli": np.abs(lqr.closed_loop_poles).tolist(),
        },
        "runs": [tr.summary() for tr in runs],
        "all_stayed_in_X": all(not tr.summary()["left_X"] for tr in runs),
    }
    write_json_atomic(out / "results.json", results)
    _print_table(runs, out)
    return out


def _print_table(runs: list[Trajectory], out: Path) -> None:
    print(f"LQR demo on the CSTR FMU: {len(runs)} runs of {runs[0].steps} steps")
    print(f"{'run':>3}  {'x0 (cA, T)':>18}  {'final (cA, T)':>20}  {'stayed in X':>11}")
    for i, tr in enumerate(runs):
        s = tr.summary()
        x0 = f"({s['x0'][0]:.3f}, {s['x0'][1]:.2f})"
        xf = f"({s['x_final'][0]:.4f}, {s['x_final'][1]:.3f})"
        print(f"{i:>3}  {x0:>18}  {xf:>20}  {'yes' if not s['left_X'] else 'NO':>11}")
    print(f"results written to {out}/ (results.json, trajectories.csv, *.png)")
