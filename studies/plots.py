"""Report plots and the one style of every study figure.

matplotlib with the non-interactive Agg backend; every figure is saved atomically as PNG at a
resolution meant for print. A reader of the paper should recognize each figure, so all studies
draw with the same conventions, kept here:

* **colors** (:data:`COLORS`, :data:`SET_STYLES`): with CIS blue, without CIS red; offline agent
  orange, retrained agent blue; the CIS blue, the RCIS orange-brown (fill and boundary), the
  constraint box X black; supervisor interventions red ×; the paper's own values dark grey
  diamonds (:data:`PAPER_MARK`). In Fig. 9 the economic agent is blue dots and the economic-zone
  agent orange crosses, as in the paper's caption;
* **axes**: the state plane as in the paper's Figs. 3 and 7, c_A (mol/L) horizontal and T (K)
  vertical; every axis label carries its unit (:func:`axis_label`);
* **titles** name the paper's figure (numbers as in its LaTeX source: 3 CIS, 4 training score,
  5-6 online states and inputs, 7 CIS and RCIS, 8 robust training score, 9 economic vs
  economic-zone) or the table or section a figure stands for (:func:`paper_title`).
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
from typing import Any  # noqa: E402

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from numpy.typing import ArrayLike  # noqa: E402

from controllers.closed_loop import Trajectory  # noqa: E402
from plantsim.io import save_figure_atomic  # noqa: E402
from plantsim.spec import Box  # noqa: E402

__all__ = [
    "COLORS",
    "PAPER_FIGURES",
    "PAPER_MARK",
    "SET_STYLES",
    "axis_label",
    "paper_title",
    "plot_compared_inputs",
    "plot_compared_states",
    "plot_state_space",
    "plot_time_series",
    "series_style",
    "training_figure",
]

# -- the style ------------------------------------------------------------------------------------
COLORS: dict[str, str] = {
    "with_cis": "#1f77b4",  # blue
    "without_cis": "#d62728",  # red
    "offline": "#ff7f0e",  # orange
    "retrained": "#1f77b4",  # blue
    "economic": "#1f77b4",  # paper Fig. 9: blue dots
    "economic-zone": "#ff7f0e",  # paper Fig. 9: orange crosses
    "regular": "#2ca02c",  # green
    "mpc": "#9467bd",  # purple
    "intervention": "#d62728",
    "constraints": "#000000",
    "max_score": "#ff7f0e",  # paper Fig. 4: "the orange horizontal line"
    "paper": "#404040",
}
"""One color per role, the same in every figure."""

SET_STYLES: dict[str, dict[str, str]] = {
    "cis": {"fill": "#9ecae1", "line": "#08519c", "label": "CIS"},
    "rcis": {"fill": "#fdae6b", "line": "#a63603", "label": "RCIS"},
}
"""Fill (cells, region) and boundary (polytope) colors of the invariant sets."""

PAPER_MARK: dict[str, Any] = {"marker": "D", "color": COLORS["paper"], "mfc": "none", "ms": 7,
                              "mew": 1.5, "ls": "none"}  # fmt: skip
"""How the paper's own values are drawn beside ours."""

PAPER_FIGURES: dict[int, str] = {
    3: "The physical constraints and the maximum CIS of the CSTR",
    4: "Average training score of proposed RL design",
    5: "Two state trajectories of RL agents during online implementation",
    6: "Two input trajectories of RL agents during online implementation",
    7: "The physical constraints and the maximum CIS and RCIS of the CSTR",
    8: "Average training score of proposed robust RL design",
    9: "State trajectories of RL agents during online implementation",
}
"""The paper's result figures by number (its LaTeX source's order of figure floats)."""

_LABELS = {"cA": "$c_A$", "T": "$T$", "Tc": "$T_c$", "cAf": "$c_{Af}$", "Tf": "$T_f$"}

# one style per compared agent or arm when its label has no role of its own
_COMPARE_COLORS = ("#ff7f0e", "#1f77b4", "#2ca02c", "#9467bd")
_STYLES = ("-", "--", ":", "-.")
_ROLE_MARKERS = {"economic": "o", "economic-zone": "x"}

_DPI = 150

matplotlib.rcParams.update(
    {
        "grid.alpha": 0.3,
        "axes.titlesize": 10,
        "axes.labelsize": 10,
        "legend.fontsize": 8,
        "legend.framealpha": 0.85,
        "figure.dpi": 100,
        "savefig.dpi": _DPI,
    }
)


def _math_name(name: str) -> str:
    """``"cA"`` → ``$c_A$``, ``"cB"`` → ``$c_B$``, ``"cAf"`` → ``$c_{Af}$``; known names as
    listed; anything else unchanged."""
    if name in _LABELS:
        return _LABELS[name]
    m = re.fullmatch(r"([a-z])([A-Z][A-Za-z0-9]*)", name)
    if m:
        sub = m.group(2)
        return f"${m.group(1)}_{{{sub}}}$" if len(sub) > 1 else f"${m.group(1)}_{sub}$"
    return name


def axis_label(name: str, unit: str) -> str:
    """An axis label with its unit, e.g. ``axis_label("cA", "mol/L") == "$c_A$ (mol/L)"``,
    ``axis_label("cB", "mol/L") == "$c_B$ (mol/L)"``."""
    return f"{_math_name(name)} ({unit})" if unit else _math_name(name)


_label = axis_label  # the name the plots below use


def paper_title(text: str, *, fig: int | None = None, ref: str = "", preset: str = "") -> str:
    """A figure title naming what of the paper it shows: ``fig`` (its number) or ``ref`` (a
    table or section), and the preset that made it.

    >>> paper_title("Training score with CIS", fig=4, preset="quick")
    'Training score with CIS (paper Fig. 4; quick preset)'
    """
    if fig is not None and fig not in PAPER_FIGURES:
        raise ValueError(f"paper figure {fig} has no analogue here; valid: {sorted(PAPER_FIGURES)}")
    parts = [f"paper Fig. {fig}" if fig is not None else ref, f"{preset} preset" if preset else ""]
    tag = "; ".join(p for p in parts if p)
    return f"{text} ({tag})" if tag else text


def training_figure(set_file: str | Path) -> tuple[int, str]:
    """``(4, "CIS")`` or ``(8, "RCIS")``: the paper figure of a training curve made with this set
    file (paper Fig. 4 trains with the CIS, Fig. 8 with the RCIS). A set file that records
    ``robust: true`` (or whose metadata does) is an RCIS; an unreadable one counts as a CIS."""
    try:
        doc = json.loads(Path(set_file).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return 4, "CIS"
    robust = isinstance(doc, dict) and bool(
        doc.get("robust")
        or (isinstance(doc.get("metadata"), dict) and doc["metadata"].get("robust"))
    )
    return (8, "RCIS") if robust else (4, "CIS")


def series_style(label: str, index: int) -> tuple[str, str | None]:
    """``(color, marker)`` of a compared series: by its role if the label names one ("offline
    agent", "economic-zone agent", ...), else the ``index``-th of a fixed cycle."""
    role = label.removesuffix(" agent").strip()
    if role in COLORS:
        return COLORS[role], _ROLE_MARKERS.get(role)
    return _COMPARE_COLORS[index % len(_COMPARE_COLORS)], None


def _set_style(region_label: str) -> dict[str, str]:
    robust = "R_r" in region_label or "RCIS" in region_label
    return SET_STYLES["rcis" if robust else "cis"]


def _draw_box(ax: plt.Axes, box: Box, label: str) -> None:
    """The constraint box X in the (c_A, T) plane (state 0 horizontal, state 1 vertical)."""
    lo, hi = box.lo, box.hi
    ax.add_patch(
        plt.Rectangle(
            (lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1],
            fill=False, ls="-", lw=1.6, ec=COLORS["constraints"], label=label,
        )
    )  # fmt: skip


def plot_state_space(
    trajectories: Sequence[Trajectory],
    path: str | Path,
    *,
    steady_state: ArrayLike | None = None,
    title: str = "Closed-loop trajectories",
) -> Path:
    """Trajectories in the (c_A, T) plane with the constraint box X; start ○, end ×.

    The axes are those of the paper's Figs. 3 and 7: c_A horizontal, T vertical.
    """
    spec = trajectories[0].spec
    fig, ax = plt.subplots(figsize=(6.0, 4.6))
    _draw_box(ax, spec.X, "constraints $X$")
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(trajectories)))
    for i, (tr, c) in enumerate(zip(trajectories, colors, strict=True)):
        ax.plot(tr.x[:, 0], tr.x[:, 1], "-", color=c, lw=1.4, label=f"run {i}")
        ax.plot(tr.x[0, 0], tr.x[0, 1], "o", color=c, ms=6, mfc="white", mew=1.5)
        ax.plot(tr.x[-1, 0], tr.x[-1, 1], "x", color=c, ms=7, mew=2)
    if steady_state is not None:
        xs = np.asarray(steady_state, dtype=np.float64)
        ax.plot(xs[0], xs[1], "*", color="crimson", ms=13, label="steady state $x_s$", zorder=5)
    ax.set_xlabel(_label(spec.state_names[0], spec.state_units[0]))
    ax.set_ylabel(_label(spec.state_names[1], spec.state_units[1]))
    pad_c, pad_T = 0.08 * spec.X.width[0], 0.15 * spec.X.width[1]
    c_all = np.concatenate([tr.x[:, 0] for tr in trajectories])
    T_all = np.concatenate([tr.x[:, 1] for tr in trajectories])
    ax.set_xlim(min(spec.X.lo[0], c_all.min()) - pad_c, max(spec.X.hi[0], c_all.max()) + pad_c)
    ax.set_ylim(min(spec.X.lo[1], T_all.min()) - pad_T, max(spec.X.hi[1], T_all.max()) + pad_T)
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
    marked = False
    for i, (tr, c) in enumerate(zip(trajectories, colors, strict=True)):
        for j in range(spec.n_x):
            axes[j].plot(tr.t, tr.x[:, j], color=c, lw=1.3, label=f"run {i}")
        for j in range(spec.n_u):
            axes[spec.n_x + j].step(tr.t[:-1], tr.u_applied[:, j], where="post", color=c, lw=1.3)
            moved = tr.intervened
            if moved.any():
                axes[spec.n_x + j].plot(
                    tr.t[:-1][moved], tr.u_applied[moved, j], "x", color=COLORS["intervention"],
                    ms=4, label=None if marked else "supervisor intervened",
                )  # fmt: skip
                marked = True
    for j in range(spec.n_x):
        for bound in (spec.X.lo[j], spec.X.hi[j]):
            axes[j].axhline(bound, ls="--", color="0.4", lw=1)
        axes[j].set_ylabel(_label(spec.state_names[j], spec.state_units[j]))
    for j in range(spec.n_u):
        ax = axes[spec.n_x + j]
        for bound in (spec.U.lo[j], spec.U.hi[j]):
            ax.axhline(bound, ls="--", color="0.4", lw=1)
        ax.set_ylabel(_label(spec.input_names[j], spec.input_units[j]))
        if marked:
            ax.legend(fontsize=8, loc="best")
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
    """Episodes of several agents (or arms) from the same starts over a safe set, in the (c_A, T)
    plane (paper Figs. 5, 9): markers at k = 0..9 and at the last step, red × where the
    supervisor intervened.

    Args:
        runs: label -> the episodes (episode ``j`` of every label starts from the same state).
            A label naming a role ("offline agent", "economic-zone agent", ...) gets that role's
            color (and in Fig. 9 the paper's marker), see :func:`series_style`.
        region: the safe set (a polytope with ``vertices()``), drawn filled in its set's color
            (the RCIS's if ``region_label`` names ``R_r`` or RCIS, else the CIS's).
        path: the PNG to write.
        region_label: legend text of the set (e.g. ``"CIS R"``).
        title: figure title (name the paper's figure in it, see :func:`paper_title`).
        T_band: a temperature zone drawn as a band (e.g. the paper's 348-352 K).
        point: a state ``(c_A, T)`` and its label (e.g. the economic optimum over R).
    """
    first = next(iter(runs.values()))[0]
    X = first.spec.X
    V = np.asarray(region.vertices())
    st = _set_style(region_label)
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    ax.fill(V[:, 0], V[:, 1], color=st["fill"], alpha=0.55, label=region_label, zorder=0)
    ax.plot(*np.r_[V, V[:1]].T, color=st["line"], lw=1.2, zorder=1)
    _draw_box(ax, X, "constraints $X$")
    if T_band is not None:
        ax.axhspan(*T_band, color="C2", alpha=0.12, label=f"zone {T_band[0]:g}-{T_band[1]:g} K")
    if point is not None:
        xp = np.asarray(point[0], dtype=np.float64)
        ax.plot(xp[0], xp[1], "*", color="gold", mec="k", ms=13, label=point[1], zorder=5)
    marked = False
    n_series = len(runs)
    for c, (name, trajs) in enumerate(runs.items()):
        color, marker = series_style(name, c)
        # earlier series wider and beneath: a curve that another one repeats stays visible
        lw = 1.2 + 1.6 * (n_series - 1 - c)
        for j, tr in enumerate(trajs):
            ax.plot(tr.x[:, 0], tr.x[:, 1], _STYLES[j % len(_STYLES)], color=color, lw=lw,
                    alpha=0.9 if c == n_series - 1 else 0.6, zorder=2 + c,
                    label=f"{name}, episode {j + 1}" if len(trajs) > 1 else name)  # fmt: skip
            marks = list(range(min(10, tr.steps))) + [tr.steps]
            ax.plot(tr.x[marks, 0], tr.x[marks, 1], marker or "o", ms=4 if marker else 3,
                    color=color, ls="none")  # fmt: skip
            dy = 3 if c % 2 == 0 else -9  # labels of the second series below its markers
            for k in (0, tr.steps):
                ax.annotate(str(k), (tr.x[k, 0], tr.x[k, 1]), fontsize=7,
                            xytext=(3, dy), textcoords="offset points")  # fmt: skip
            iv = np.flatnonzero(tr.intervened)
            if iv.size:
                ax.plot(tr.x[iv, 0], tr.x[iv, 1], "x", color=COLORS["intervention"], ms=7,
                        mew=1.8, ls="none", zorder=6,
                        label=None if marked
                        else "supervisor stepped in (in these episodes)")  # fmt: skip
                marked = True
    pad_c, pad_T = 0.02 * X.width[0], 0.02 * X.width[1]
    ax.set_xlim(X.lo[0] - pad_c, X.hi[0] + pad_c)
    ax.set_ylim(X.lo[1] - pad_T, X.hi[1] + pad_T)
    ax.set_xlabel(_label(first.spec.state_names[0], first.spec.state_units[0]))
    ax.set_ylabel(_label(first.spec.state_names[1], first.spec.state_units[1]))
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
    """The applied input of the same episodes, one panel per episode (paper Fig. 6); one legend
    above the panels."""
    n = len(next(iter(runs.values())))
    first = next(iter(runs.values()))[0]
    U = first.spec.U
    fig, axes = plt.subplots(n, 1, figsize=(6.4, 2.3 * n + 0.9), sharex=True, squeeze=False)
    handles: dict[str, Any] = {}
    for j in range(n):
        ax = axes[j, 0]
        for c, (name, trajs) in enumerate(runs.items()):
            tr = trajs[j]
            color, _ = series_style(name, c)
            lw = 0.8 + 1.4 * (len(runs) - 1 - c)  # earlier series wider, beneath
            (line,) = ax.step(np.arange(tr.steps), tr.u_applied[:, 0], where="post", color=color,
                              lw=lw, alpha=0.9 if c == len(runs) - 1 else 0.6,
                              zorder=2 + c)  # fmt: skip
            handles.setdefault(name, line)
            iv = np.flatnonzero(tr.intervened)
            if iv.size:
                handles.setdefault("supervisor stepped in (in these episodes)", ax.plot(
                    iv, tr.u_applied[iv, 0], "x", color=COLORS["intervention"], ms=7, mew=1.8,
                    ls="none", zorder=9)[0])  # fmt: skip
        for bound in (U.lo[0], U.hi[0]):
            ax.axhline(bound, ls="--", color="0.4", lw=0.8)
        ax.set_ylim(U.lo[0] - 1, U.hi[0] + 1)
        ax.set_ylabel(_label(first.spec.input_names[0], first.spec.input_units[0]))
        ax.set_title(f"episode {j + 1}", fontsize=9)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel(f"time step k (dt = {first.spec.dt:g} min)")
    fig.suptitle(title, fontsize=10)
    fig.legend(list(handles.values()), list(handles), loc="upper center", ncol=len(handles),
               fontsize=8, bbox_to_anchor=(0.5, 0.97), frameon=False)  # fmt: skip
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    out = save_figure_atomic(fig, path, dpi=_DPI)
    plt.close(fig)
    return out
