"""How much a closed loop moves its inputs and how well its states settle.

:func:`measure_movement` takes a batch of closed-loop episodes (states ``(n, T+1, n_x)``, applied
inputs ``(n, T, n_u)``) and the plant's input box U and gives, per episode, the mean and largest
``|u_k - u_{k-1}|`` per step of each input (physical units), the share of steps at which each
input sits at a bound of U (within ``BOUND_TOL`` of U's width), and each state's peak-to-peak
range over the last quarter of the episode; :func:`policy_movement` runs a batched policy alone
(no supervisor) on a batch plant and measures its episodes that stay in a set.
:meth:`Movement.summary` is the JSON digest a study
records per controller; :meth:`Movement.columns` / :meth:`Movement.from_rows` carry the
per-episode values in an episode's row (:func:`controllers.online.episode_row`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.spec import Box, PlantSpec

__all__ = [
    "BOUND_TOL",
    "Movement",
    "episode_columns",
    "measure_movement",
    "movement_of",
    "policy_movement",
    "rows_summary",
]

BOUND_TOL = 1e-3
"""An input is at a bound of U when within this share of U's width of it."""


@dataclass(frozen=True)
class Movement:
    """Per-episode input movement and settling of ``n`` episodes.

    Attributes:
        du_mean: mean ``|u_k - u_{k-1}|`` over the episode's steps, per input, ``(n, n_u)``.
        du_max: largest ``|u_k - u_{k-1}|``, per input, ``(n, n_u)``.
        at_bound: share of the steps whose input is at a bound of U, per input, ``(n, n_u)``.
        tail_p2p: peak-to-peak of each state over the last quarter of the episode, ``(n, n_x)``.
    """

    du_mean: NDArray[np.float64]
    du_max: NDArray[np.float64]
    at_bound: NDArray[np.float64]
    tail_p2p: NDArray[np.float64]

    def summary(self, spec: PlantSpec) -> dict[str, Any]:
        """JSON digest over the episodes, keyed by input and state names: the mean of the
        episodes' mean ``|Δu|`` per step (the mean per step, the episodes being of one length),
        the largest ``|Δu|``, the share of steps at a bound of U, the mean peak-to-peak of each
        state in the last quarter of an episode."""
        u_names, x_names = spec.input_names, spec.state_names

        def named(names: Sequence[str], v: NDArray[np.float64]) -> dict[str, float]:
            return {n: float(x) for n, x in zip(names, v, strict=True)}

        return {
            "episodes": len(self.du_mean),
            "mean_abs_du_per_step": named(u_names, self.du_mean.mean(axis=0)),
            "max_abs_du_per_step": named(u_names, self.du_max.max(axis=0)),
            "share_of_steps_at_U_bound": named(u_names, self.at_bound.mean(axis=0)),
            "tail_peak_to_peak_mean": named(x_names, self.tail_p2p.mean(axis=0)),
            "input_units": dict(zip(u_names, spec.input_units, strict=True)),
            "state_units": dict(zip(x_names, spec.state_units, strict=True)),
            "bound_tol_share_of_U_width": BOUND_TOL,
            "tail": "the last quarter of each episode's states",
        }

    def columns(self, spec: PlantSpec, i: int = 0) -> dict[str, float]:
        """Episode ``i``'s values as row columns: ``du_mean_<u>``, ``du_max_<u>``,
        ``at_bound_<u>``, ``tail_p2p_<x>``."""
        out: dict[str, float] = {}
        for j, n in enumerate(spec.input_names):
            out[f"du_mean_{n}"] = float(self.du_mean[i, j])
            out[f"du_max_{n}"] = float(self.du_max[i, j])
            out[f"at_bound_{n}"] = float(self.at_bound[i, j])
        for j, n in enumerate(spec.state_names):
            out[f"tail_p2p_{n}"] = float(self.tail_p2p[i, j])
        return out

    @classmethod
    def from_rows(cls, rows: Sequence[dict[str, Any]], spec: PlantSpec) -> Movement | None:
        """The episodes of rows holding :meth:`columns`; None when there are no rows or one
        lacks them."""
        u, x = spec.input_names, spec.state_names
        need = [f"{p}_{n}" for p in ("du_mean", "du_max", "at_bound") for n in u]
        need += [f"tail_p2p_{n}" for n in x]
        if not rows or any(k not in r for r in rows for k in need):
            return None

        def col(prefix: str, names: Sequence[str]) -> NDArray[np.float64]:
            return np.array([[r[f"{prefix}_{n}"] for n in names] for r in rows], dtype=np.float64)

        return cls(col("du_mean", u), col("du_max", u), col("at_bound", u), col("tail_p2p", x))


def measure_movement(x: ArrayLike, u: ArrayLike, U: Box, *, tol: float = BOUND_TOL) -> Movement:
    """Input movement and settling of a batch of episodes.

    Args:
        x: states ``(n, T+1, n_x)`` (or one episode ``(T+1, n_x)``).
        u: applied inputs ``(n, T, n_u)`` (or ``(T, n_u)``), ``T >= 2``.
        U: the plant's input box.
        tol: at a bound when within ``tol * width`` of it.

    The tail is the states ``x_k`` with ``k >= (3 T) // 4``.

    >>> from plantsim.spec import Box
    >>> U = Box(np.array([0.0]), np.array([10.0]))
    >>> m = measure_movement(np.zeros((5, 1)), np.array([[0.0], [10.0], [4.0], [10.0]]), U)
    >>> m.du_mean.tolist(), m.du_max.tolist(), m.at_bound.tolist()
    ([[7.333333333333333]], [[10.0]], [[0.75]])
    """
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    if x.ndim == 2:
        x, u = x[None], u[None]
    if x.ndim != 3 or u.ndim != 3 or x.shape[:2] != (u.shape[0], u.shape[1] + 1):
        raise ValueError(
            f"states (n, T+1, n_x) and inputs (n, T, n_u) expected, got {x.shape} and {u.shape}"
        )
    T = u.shape[1]
    if T < 2:
        raise ValueError(f"an episode needs at least 2 steps to move its input, got {T}")
    du = np.abs(np.diff(u, axis=1))
    lo, hi = np.asarray(U.lo, dtype=np.float64), np.asarray(U.hi, dtype=np.float64)
    eps = tol * (hi - lo)
    at = (u <= lo + eps) | (u >= hi - eps)
    tail = x[:, (3 * T) // 4 :, :]
    return Movement(
        du_mean=du.mean(axis=1),
        du_max=du.max(axis=1),
        at_bound=at.mean(axis=1),
        tail_p2p=np.ptp(tail, axis=1),
    )


def movement_of(trajectories: Sequence[Any], *, tol: float = BOUND_TOL) -> Movement:
    """:func:`measure_movement` of :class:`~controllers.closed_loop.Trajectory` runs of one
    length (their plant's U)."""
    U = trajectories[0].spec.U
    x = np.stack([t.x for t in trajectories])
    u = np.stack([t.u_applied for t in trajectories])
    return measure_movement(x, u, U, tol=tol)


def episode_columns(traj: Any) -> dict[str, float]:
    """One :class:`~controllers.closed_loop.Trajectory`'s :meth:`Movement.columns` (none for a
    run of fewer than 2 steps, whose input cannot move)."""
    return movement_of([traj]).columns(traj.spec) if traj.steps >= 2 else {}


def rows_summary(rows: Sequence[dict[str, Any]], spec: PlantSpec) -> dict[str, Any] | None:
    """:meth:`Movement.summary` of the episodes' rows (None when a row lacks the columns)."""
    m = Movement.from_rows(rows, spec)
    return None if m is None else m.summary(spec)


def policy_movement(
    policy: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    plant: Any,
    region: Any,
    x0: ArrayLike,
    episode_steps: int,
) -> tuple[Movement | None, int]:
    """The batched ``policy`` applied directly (no supervisor) from each row of ``x0`` for
    ``episode_steps`` steps on ``plant`` (a :class:`~plantsim.plant.BatchPlant`, in chunks of
    its ``n`` instances), as the failure-rate test runs it; an episode whose state leaves
    ``region`` is stopped there (parked at its start) and not measured.

    Returns:
        The :func:`measure_movement` of the episodes that stayed in ``region`` throughout
        (None if none did, or ``episode_steps < 2``) and their number.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    n = plant.n
    xs: list[NDArray[np.float64]] = []
    us: list[NDArray[np.float64]] = []
    for start in range(0, len(x0), n):
        m = min(n, len(x0) - start)
        init = x0[np.resize(np.arange(start, start + m), n)]
        plant.reset(init)
        x = init.copy()
        X = np.empty((n, episode_steps + 1, x0.shape[1]))
        Uu: NDArray[np.float64] | None = None
        X[:, 0] = init
        failed = np.zeros(n, dtype=bool)
        failed[m:] = True  # padding
        for k in range(episode_steps):
            u = np.asarray(policy(x), dtype=np.float64)
            if Uu is None:
                Uu = np.empty((n, episode_steps, u.shape[1]))
            Uu[:, k] = u
            x = np.asarray(plant.step(u), dtype=np.float64).copy()
            X[:, k + 1] = x
            out = ~np.asarray(region.contains(x), dtype=bool) & ~failed
            if out.any():
                idx = np.flatnonzero(out)
                failed[idx] = True
                plant.reset(init[idx], index=idx)
                x[idx] = init[idx]
            if failed.all():
                break
        keep = np.flatnonzero(~failed)
        if len(keep) and Uu is not None:
            xs.append(X[keep])
            us.append(Uu[keep])
    kept = sum(len(a) for a in xs)
    if kept == 0 or episode_steps < 2:
        return None, kept
    return measure_movement(np.concatenate(xs), np.concatenate(us), plant.spec.U), kept
