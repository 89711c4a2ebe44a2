"""The one closed-loop runner: plant, controller, supervisor, disturbance → :class:`Trajectory`.

Every study that simulates a loop goes through :func:`run_closed_loop`, so proposed and applied
inputs, interventions and their reasons are recorded the same way everywhere (paper Fig. 1: the
Safety Supervisor sits between the agent and the environment).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.base import Controller, Supervisor
from plantsim.io import write_bytes_atomic, write_csv_atomic
from plantsim.plant import Plant
from plantsim.spec import PlantSpec

__all__ = [
    "Trajectory",
    "run_closed_loop",
    "save_trajectories_csv",
    "save_trajectories_npz",
]

Disturbance = Callable[[int, NDArray[np.float64], np.random.Generator], ArrayLike]


@dataclass(frozen=True)
class Trajectory:
    """One closed-loop run of ``K`` steps.

    Attributes:
        t: sample times (min), shape ``(K+1,)``, ``t_k = k dt``.
        x: states, shape ``(K+1, n_x)``; ``x[0]`` is the initial state.
        u_proposed: the controller's inputs, shape ``(K, n_u)``.
        u_applied: the inputs applied to the plant, shape ``(K, n_u)``.
        w: the disturbances applied, shape ``(K, n_w)``.
        intervened: whether the supervisor changed the input, shape ``(K,)``.
        reasons: the supervisor's reason at each step ("" where it did not intervene).
        spec: the plant specification (names and units).
        decisions: the supervisor's decision record per step (e.g.
            :class:`controllers.supervisor.Decision`: source, tries, updates, prediction,
            margin, reason, time); empty without a supervisor that keeps records.
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u_proposed: NDArray[np.float64]
    u_applied: NDArray[np.float64]
    w: NDArray[np.float64]
    intervened: NDArray[np.bool_]
    spec: PlantSpec
    reasons: tuple[str, ...] = field(default=())
    decisions: tuple[Any, ...] = field(default=())

    @property
    def u(self) -> NDArray[np.float64]:
        """The applied inputs (alias of ``u_applied``)."""
        return self.u_applied

    @property
    def steps(self) -> int:
        """Number of steps ``K``."""
        return len(self.u_applied)

    def max_violation(self) -> float:
        """Largest distance outside the state box X over the run (0 when it stayed inside), scaled
        by each state's range so that states of different units compare."""
        X = self.spec.X
        over = np.maximum(self.x - X.hi, X.lo - self.x) / X.width
        return float(max(0.0, over.max()))

    def summary(self) -> dict[str, Any]:
        """A JSON-ready digest: initial and final state, range of each state, interventions."""
        names = self.spec.state_names
        return {
            "x0": self.x[0].tolist(),
            "x_final": self.x[-1].tolist(),
            "min": dict(zip(names, self.x.min(axis=0).tolist(), strict=True)),
            "max": dict(zip(names, self.x.max(axis=0).tolist(), strict=True)),
            "left_X": bool(self.max_violation() > 0.0),
            "max_violation_scaled": self.max_violation(),
            "interventions": int(self.intervened.sum()),
        }


def save_trajectories_npz(path: str | Path, trajectories: Sequence[Trajectory]) -> Path:
    """Save runs (atomically) to one .npz: arrays ``t_i, x_i, u_proposed_i, u_applied_i, w_i,
    intervened_i`` for run ``i``."""
    import io

    arrays: dict[str, NDArray[Any]] = {}
    for i, tr in enumerate(trajectories):
        for name in ("t", "x", "u_proposed", "u_applied", "w", "intervened"):
            arrays[f"{name}_{i}"] = getattr(tr, name)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return write_bytes_atomic(path, buf.getvalue())


def save_trajectories_csv(path: str | Path, trajectories: Sequence[Trajectory]) -> Path:
    """Write runs in long format, one row per step: ``run, k, t, x, u_proposed, u, w``."""
    if not trajectories:
        raise ValueError("no trajectories to save")
    spec = trajectories[0].spec
    header = [
        "run",
        "k",
        "t",
        *spec.state_names,
        *(f"{n}_proposed" for n in spec.input_names),
        *spec.input_names,
        *(f"w_{n}" for n in spec.disturbance_names),
        "intervened",
    ]
    rows = []
    nan_u = [float("nan")] * spec.n_u
    nan_w = [float("nan")] * spec.n_w
    for r, tr in enumerate(trajectories):
        for k in range(tr.steps + 1):
            last = k == tr.steps  # the final state has no input after it
            rows.append(
                [
                    r,
                    k,
                    float(tr.t[k]),
                    *map(float, tr.x[k]),
                    *(nan_u if last else map(float, tr.u_proposed[k])),
                    *(nan_u if last else map(float, tr.u_applied[k])),
                    *(nan_w if last else map(float, tr.w[k])),
                    0 if last else int(tr.intervened[k]),
                ]
            )
    return write_csv_atomic(path, header, rows)


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    x0: ArrayLike,
    steps: int,
    *,
    supervisor: Supervisor | None = None,
    disturbance: Disturbance | ArrayLike | None = None,
    rng: np.random.Generator | None = None,
) -> Trajectory:
    """Run ``steps`` sampling periods from ``x0`` and record everything.

    Args:
        plant: what really happens (e.g. an :class:`~plantsim.fmu_plant.FMUPlant`).
        controller: proposes ``u = act(x)``.
        x0: initial state ``(n_x,)``.
        steps: number of sampling periods (≥ 1).
        supervisor: optional; ``certify(x, u)`` decides the applied input.
        disturbance: ``None`` (w = 0), an array ``(steps, n_w)``, or a callable
            ``(k, x, rng) -> w`` such as :class:`~plantsim.disturbance.UniformDisturbance`;
            one with ``needs_input = True`` is called ``(k, x, rng, u_applied)``
            (:class:`~plantsim.disturbance.AdversarialDisturbance`).
        rng: generator for random disturbances (default: ``numpy.random.default_rng(0)``).

    Returns:
        The :class:`Trajectory`.
    """
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    spec = plant.spec
    rng = rng if rng is not None else np.random.default_rng(0)
    w_table: NDArray[np.float64] | None = None
    if disturbance is not None and not callable(disturbance):
        w_table = np.asarray(disturbance, dtype=np.float64)
        if w_table.shape != (steps, spec.n_w):
            raise ValueError(
                f"a disturbance array must have shape ({steps}, {spec.n_w}), got {w_table.shape}"
            )
    x = np.empty((steps + 1, spec.n_x))
    u_prop = np.empty((steps, spec.n_u))
    u_app = np.empty((steps, spec.n_u))
    w = np.zeros((steps, spec.n_w))
    intervened = np.zeros(steps, dtype=bool)
    reasons: list[str] = []
    records: list[Any] = []
    x[0] = plant.reset(x0)
    for k in range(steps):
        u_prop[k] = controller.act(x[k])
        if supervisor is not None:
            cert = supervisor.certify(x[k], u_prop[k])
            u_app[k] = cert.u_applied
            intervened[k] = cert.intervened
            reasons.append(cert.reason)
            if cert.record is not None:
                records.append(cert.record)
        else:
            u_app[k] = u_prop[k]
            reasons.append("")
        if w_table is not None:
            w[k] = w_table[k]
        elif getattr(disturbance, "needs_input", False):  # e.g. AdversarialDisturbance
            w[k] = disturbance(k, x[k], rng, u_app[k])  # type: ignore[operator,misc]
        elif disturbance is not None:
            w[k] = disturbance(k, x[k], rng)  # type: ignore[operator]
        x[k + 1] = plant.step(u_app[k], w[k] if disturbance is not None else None)
    t = np.arange(steps + 1) * spec.dt
    return Trajectory(
        t=t,
        x=x,
        u_proposed=u_prop,
        u_applied=u_app,
        w=w,
        intervened=intervened,
        spec=spec,
        reasons=tuple(reasons),
        decisions=tuple(records),
    )
