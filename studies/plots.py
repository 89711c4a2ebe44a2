"""Report plots of closed-loop runs: the state-space picture and the time series.

matplotlib with the non-interactive Agg backend; every figure is saved atomically as PNG at a
resolution meant for print (a reader of the paper compares them with its Figs. 6-7).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
from typing import Any  # noqa: E402

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import ArrayLike  # noqa: E402

from plantsim.io import save_figure_atomic  # noqa: E402
from plantsim.spec import Box  # noqa: E402
from studies.runner import Trajectory  # noqa: E402

__all__ = [
    "plot_compared_inputs",
    "plot_compared_states",
    "plot_state_space",
    "plot_time_series",
]

# one color per compared agent or arm, the same in every study's figures
_COMPARE_COLORS = ("C1", "C0", "C2", "C4")
_STYLES = ("-", "--", ":", "-.")

_DPI = 150


def _label(name: str, unit: str) -> str:
    pretty = {"cA": "$c_A$", "T": "$T$", "Tc": "$T_c$"}.get(name, name)
    return f"{pretty} ({unit})"


def _draw_box(ax: plt.Axes, box: Box, label: str) -> None:
    lo, hi = box.lo, box.hi
    ax.add_patch(
        plt.Rectangle(
            (lo[1], lo[0]),
            hi[1] - lo[1],
            hi[0] - lo[0],
            fill=False,
            ls="--",
            lw=1.2,
            ec="0.3",
            label=label,
        )
    )


def plot_state_space(
    trajectories: Sequence[Trajectory],
    path: str | Path,
    *,
    steady_state: ArrayLike | None = None,
    title: str = "Closed-loop trajectories",
) -> Path:
    """Trajectories in the (T, c_A) plane with the constraint box X; start ○, end ×.

    The paper draws T on the horizontal axis and c_A on the vertical one; so do we.
    """
    spec = trajectories[0].spec
    fig, ax = plt.subplots(figsize=(6.0, 4.6))
    _draw_box(ax, spec.X, "constraints $X$")
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(trajectories)))
    for i, (tr, c) in enumerate(zip(trajectories, colors, strict=True)):
        ax.plot(tr.x[:, 1], tr.x[:, 0], "-", color=c, lw=1.4, label=f"run {i}")
        ax.plot(tr.x[0, 1], tr.x[0, 0], "o", color=c, ms=6, mfc="white", mew=1.5)
        ax.plot(tr.x[-1, 1], tr.x[-1, 0], "x", color=c, ms=7, mew=2)
    if steady_state is not None:
        xs = np.asarray(steady_state, dtype=np.float64)
        ax.plot(xs[1], xs[0], "*", color="crimson", ms=13, label="steady state $x_s$", zorder=5)
    ax.set_xlabel(_label(spec.state_names[1], spec.state_units[1]))
    ax.set_ylabel(_label(spec.state_names[0], spec.state_units[0]))
    pad_T, pad_c = 0.15 * spec.X.width[1], 0.08 * spec.X.width[0]
    T_all = np.concatenate([tr.x[:, 1] for tr in trajectories])
    c_all = np.concatenate([tr.x[:, 0] for tr in trajectories])
    ax.set_xlim(min(spec.X.lo[1], T_all.min()) - pad_T, max(spec.X.hi[1], T_all.max()) + pad_T)
    ax.set_ylim(min(spec.X.lo[0], c_all.min()) - pad_c, max(spec.X.hi[0], c_all.max()) + pad_c)
    ax.set_title(title + "  (○ start, × end)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best", ncol=2)
    fig.tight_layout()
    out = save_figure_atomic(fig, path, dpi=_DPI)
    plt.close(fig)
    return out


def plot_time_series(
    trajectories: Sequence[Trajectory], path: str | Path, *, title: str = "Closed-loop response"
) -> Path:
    """States and applied inputs over time, one panel each, with their bounds dashed."""
    spec = trajectories[0].spec
    n_panels = spec.n_x + spec.n_u
    fig, axes = plt.subplots(n_panels, 1, figsize=(6.4, 2.0 * n_panels + 0.6), sharex=True)
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(trajectories)))
    for i, (tr, c) in enumerate(zip(trajectories, colors, strict=True)):
        for j in range(spec.n_x):
            axes[j].plot(tr.t, tr.x[:, j], color=c, lw=1.3, label=f"run {i}")
        for j in range(spec.n_u):
            axes[spec.n_x + j].step(tr.t[:-1], tr.u_applied[:, j], where="post", color=c, lw=1.3)
            moved = tr.intervened
            if moved.any():
                axes[spec.n_x + j].plot(
                    tr.t[:-1][moved], tr.u_applied[moved, j], "r.", ms=4, label="intervention"
                )
    for j in range(spec.n_x):
        for bound in (spec.X.lo[j], spec.X.hi[j]):
            axes[j].axhline(bound, ls="--", color="0.4", lw=1)
        axes[j].set_ylabel(_label(spec.state_names[j], spec.state_units[j]))
    for j in range(spec.n_u):
        ax = axes[spec.n_x + j]
        for bound in (spec.U.lo[j], spec.U.hi[j]):
            ax.axhline(bound, ls="--", color="0.4", lw=1)
        ax.set_ylabel(_label(spec.input_names[j], spec.input_units[j]))
    axes[-1].set_xlabel("time (min)")
    axes[0].set_title(title + "  (dashed: constraints)")
    axes[0].legend(fontsize=8, ncol=3, loc="best")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = save_figure_atomic(fig, path, dpi=_DPI)
    plt.close(fig)
    return out


def plot_compared_states(
    runs: dict[str, Sequence[Trajectory]],
    region: Any,
    path: str | Path,
    region_label: str,
    title: str,
    *,
    T_band: tuple[float, float] | None = None,
    point: tuple[ArrayLike, str] | None = None,
) -> Path:
    """Episodes of several agents (or arms) from the same starts over a safe set, in the (T, c_A)
    plane (paper Figs. 6, 9): markers at k = 0..9 and at the last step, red × where the
    supervisor intervened.

    Args:
        runs: label -> the episodes (episode ``j`` of every label starts from the same state).
        region: the safe set (a polytope with ``vertices()``), drawn filled.
        path: the PNG to write.
        region_label: legend text of the set (e.g. ``"CIS R"``).
        title: figure title (name the paper's figure in it).
        T_band: a temperature zone drawn as a band (e.g. the paper's 348-352 K).
        point: a state ``(c_A, T)`` and its label (e.g. the economic optimum over R).
    """
    first = next(iter(runs.values()))[0]
    X = first.spec.X
    V = np.asarray(region.vertices())
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    ax.fill(V[:, 1], V[:, 0], color="0.85", label=region_label, zorder=0)
    ax.plot(*np.r_[V, V[:1]][:, ::-1].T, color="0.4", lw=1.0, zorder=1)
    if T_band is not None:
        ax.axvspan(*T_band, color="C2", alpha=0.12, label=f"zone {T_band[0]:g}-{T_band[1]:g} K")
    if point is not None:
        xp = np.asarray(point[0], dtype=np.float64)
        ax.plot(xp[1], xp[0], "*", color="k", ms=11, label=point[1], zorder=5)
    marked = False
    for c, (name, trajs) in enumerate(runs.items()):
        color = _COMPARE_COLORS[c % len(_COMPARE_COLORS)]
        for j, tr in enumerate(trajs):
            ax.plot(tr.x[:, 1], tr.x[:, 0], _STYLES[j % len(_STYLES)], color=color, lw=1.2,
                    label=f"{name}, episode {j + 1}")  # fmt: skip
            marks = list(range(min(10, tr.steps))) + [tr.steps]
            ax.plot(tr.x[marks, 1], tr.x[marks, 0], "o", ms=3, color=color)
            for k in (0, tr.steps):
                ax.annotate(str(k), (tr.x[k, 1], tr.x[k, 0]), fontsize=7,
                            xytext=(3, 3), textcoords="offset points")  # fmt: skip
            iv = np.flatnonzero(tr.intervened)
            if iv.size:
                ax.plot(tr.x[iv, 1], tr.x[iv, 0], "x", color="C3", ms=6, mew=1.5,
                        label=None if marked else "supervisor intervened")  # fmt: skip
                marked = True
    ax.set_xlim(X.lo[1], X.hi[1])
    ax.set_ylim(X.lo[0], X.hi[0])
    ax.set_xlabel(_label(first.spec.state_names[1], first.spec.state_units[1]))
    ax.set_ylabel(_label(first.spec.state_names[0], first.spec.state_units[0]))
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    out = save_figure_atomic(fig, path, dpi=_DPI)
    plt.close(fig)
    return out


def plot_compared_inputs(
    runs: dict[str, Sequence[Trajectory]], path: str | Path, title: str
) -> Path:
    """The applied input of the same episodes, one panel per episode (paper Fig. 7)."""
    n = len(next(iter(runs.values())))
    first = next(iter(runs.values()))[0]
    U = first.spec.U
    fig, axes = plt.subplots(n, 1, figsize=(6.4, 2.4 * n), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        marked = False
        for c, (name, trajs) in enumerate(runs.items()):
            tr = trajs[j]
            color = _COMPARE_COLORS[c % len(_COMPARE_COLORS)]
            ax.step(np.arange(tr.steps), tr.u_applied[:, 0], where="post", color=color, lw=1.0,
                    label=name)  # fmt: skip
            iv = np.flatnonzero(tr.intervened)
            if iv.size:
                ax.plot(iv, tr.u_applied[iv, 0], "x", color="C3", ms=5,
                        label=None if marked else "supervisor intervened")  # fmt: skip
                marked = True
        ax.set_ylim(U.lo[0] - 1, U.hi[0] + 1)
        ax.set_ylabel(_label(first.spec.input_names[0], first.spec.input_units[0]))
        ax.set_title(f"episode {j + 1}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel(f"time step k (dt = {first.spec.dt:g} min)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = save_figure_atomic(fig, path, dpi=_DPI)
    plt.close(fig)
    return out
