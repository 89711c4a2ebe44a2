"""The paper's requirement ``min r1 > r2`` over the reward set: the check and a suggested ``r2``.

:func:`check_objective` evaluates ``r1`` over the vertices, edges and samples of the reward set
``R`` and raises :class:`~plantsim.errors.ObjectiveError` saying by how much the requirement
fails; :func:`suggest_r2` proposes an ``r2`` that keeps a margin below ``min r1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plantsim.errors import ObjectiveError
from plantsim.sets import Polytope
from plantsim.spec import Box, PlantSpec

__all__ = ["DEFAULT_R2_MARGIN", "ObjectiveCheck", "check_objective", "suggest_r2"]

DEFAULT_R2_MARGIN = 500.0
"""Default gap ``min r1 - r2`` that :func:`suggest_r2` keeps (score units per step)."""

Array = NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# min r1 > r2 over the reward set


@dataclass(frozen=True)
class ObjectiveCheck:
    """The minimum (and maximum) of ``r1`` over the reward set, and its slack against ``r2``.

    Attributes:
        min_r1: smallest ``r1`` found over ``x' ∈ R``, ``u ∈ U`` (score units per step).
        max_r1: largest ``r1`` found.
        argmin_x_next: the ``x'`` of ``min_r1``, shape ``(n_x,)``.
        argmin_u: the ``u`` of ``min_r1``, shape ``(n_u,)``.
        r2: the reward outside ``R``.
        slack: ``min_r1 - r2``; the paper requires it ``> 0``.
        exact: ``min_r1`` is the exact minimum (objective with a vertex minimum); otherwise the
            minimum over the sampled points, an upper bound on the true one.
        n_points: number of ``(x, u, x')`` evaluated.
    """

    min_r1: float
    max_r1: float
    argmin_x_next: NDArray[np.float64]
    argmin_u: NDArray[np.float64]
    r2: float
    slack: float
    exact: bool
    n_points: int

    @property
    def ok(self) -> bool:
        """``min r1 > r2``."""
        return self.slack > 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "min_r1": self.min_r1,
            "max_r1": self.max_r1,
            "argmin_x_next": self.argmin_x_next.tolist(),
            "argmin_u": self.argmin_u.tolist(),
            "r2": self.r2,
            "slack": self.slack,
            "exact": self.exact,
            "n_points": self.n_points,
        }


def _region_points(region: Polytope, rng: np.random.Generator, n: int) -> Array:
    """Vertices, points along the edges (2-D polytopes) and ``n`` uniform samples of ``region``."""
    V = np.asarray(region.vertices(), dtype=np.float64)
    if len(V) == 0:
        raise ObjectiveError(f"the reward set {region!r} is empty")
    parts = [V]
    if V.shape[1] == 2 and len(V) > 2:
        t = np.linspace(0.0, 1.0, 33)[1:-1, None, None]
        W = np.roll(V, -1, axis=0)
        parts.append((V[None] + t * (W - V)[None]).reshape(-1, 2))
    parts.append(np.asarray(region.sample(rng, n), dtype=np.float64))
    return np.concatenate(parts)


def check_objective(
    objective: Any,
    region: Polytope | Box,
    spec: PlantSpec,
    r2: float,
    *,
    n_samples: int = 4096,
    seed: int = 0,
    raise_on_failure: bool = True,
) -> ObjectiveCheck:
    """Check the paper's requirement ``min r1 > r2`` over the reward set ``R`` (Sec. 3.3).

    ``r1`` is evaluated on ``x'`` = the vertices of ``R``, points along its edges (2-D) and
    ``n_samples`` uniform samples, each with every vertex of ``U`` and one uniform input, and with
    ``x`` a shuffled copy of the ``x'`` (the objectives here ignore ``x``). For an objective with
    a vertex minimum (:attr:`Regular.vertex_minimum` etc.) the minimum over the vertices is the
    exact one; for others the sampled minimum is an upper bound on it.

    Args:
        objective: a :class:`~plantsim.transitions.StageReward` (e.g. from :func:`make_objective`).
        region: the reward set ``R`` (the CIS/RCIS polytope, or the box X).
        spec: the plant (its input box U and sizes).
        r2: the reward outside ``R`` (paper: -1,000).
        n_samples: uniform samples of ``R``.
        seed: seed of the samples.
        raise_on_failure: raise :class:`ObjectiveError` when ``min r1 <= r2`` (else only report).

    Raises:
        ObjectiveError: ``min r1 <= r2`` (the message gives the shortfall, the worst state and a
            suggested ``r2``), or ``r1`` is not finite somewhere in ``R``.

    Example:
        >>> from plantsim.cstr import CSTR_SPEC
        >>> from plantsim.rewards import make_objective
        >>> R = Polytope.from_box(CSTR_SPEC.X)
        >>> c = check_objective(make_objective("economic"), R, CSTR_SPEC, r2=-1000.0)
        >>> c.min_r1, c.exact
        (0.0, True)
    """
    if not math.isfinite(r2):
        raise ObjectiveError(f"r2 must be finite, got {r2}")
    if region.dim != spec.n_x:
        raise ObjectiveError(
            f"the reward set is {region.dim}-D but plant {spec.name!r} has {spec.n_x} states"
        )
    rng = np.random.default_rng(seed)
    P = _region_points(
        Polytope.from_box(region) if isinstance(region, Box) else region, rng, n_samples
    )
    Uv = spec.U.vertices()
    blocks_u = [np.repeat(v[None], len(P), axis=0) for v in Uv]
    blocks_u.append(spec.U.sample(rng, len(P)))
    x_next = np.concatenate([P] * len(blocks_u))
    u = np.concatenate(blocks_u)
    x = x_next[rng.permutation(len(x_next))]
    r1 = np.asarray(objective(x, u, x_next), dtype=np.float64)
    if r1.shape != (len(x_next),):
        raise ObjectiveError(f"{objective!r} returned shape {r1.shape}, not ({len(x_next)},)")
    bad = ~np.isfinite(r1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ObjectiveError(
            f"{objective!r} is not finite at x' = {x_next[i].tolist()}, u = {u[i].tolist()}"
        )
    i = int(np.argmin(r1))
    res = ObjectiveCheck(
        min_r1=float(r1[i]),
        max_r1=float(r1.max()),
        argmin_x_next=x_next[i].copy(),
        argmin_u=u[i].copy(),
        r2=float(r2),
        slack=float(r1[i] - r2),
        exact=bool(getattr(objective, "vertex_minimum", False)),
        n_points=len(r1),
    )
    if raise_on_failure and not res.ok:
        name = getattr(objective, "name", type(objective).__name__)
        raise ObjectiveError(
            f"objective {name!r} breaks min r1 > r2 over the reward set (paper Sec. 3.3): "
            f"min r1 = {res.min_r1:.6g} at x' = {np.round(res.argmin_x_next, 6).tolist()}, "
            f"u = {np.round(res.argmin_u, 6).tolist()}, but r2 = {r2:.6g}: it fails by "
            f"{-res.slack:.6g} (score units per step). Use r2 < {res.min_r1:.6g}, e.g. "
            f"r2 = {_suggest(res.min_r1, r2, DEFAULT_R2_MARGIN):.6g} (suggest_r2, margin "
            f"{DEFAULT_R2_MARGIN:g})"
        )
    return res


def _suggest(min_r1: float, r2: float, margin: float) -> float:
    if min_r1 - r2 >= margin:
        return r2
    return math.floor((min_r1 - margin) / 100.0) * 100.0


def suggest_r2(
    objective: Any,
    region: Polytope | Box,
    spec: PlantSpec,
    *,
    r2: float = -1_000.0,
    margin: float = DEFAULT_R2_MARGIN,
    **check_kw: Any,
) -> float:
    """An ``r2`` that keeps ``min r1 - r2 >= margin`` over ``R``.

    The paper's ``r2`` is kept when it already sits at least ``margin`` below ``min r1``;
    otherwise ``r2 := min r1 - margin``, rounded down to a multiple of 100. The default margin,
    500 score units per step (half the paper's penalty ``|r2| = 1,000``), keeps the worst step
    inside ``R`` clearly better than leaving it; ``min r1 > r2`` alone allows a gap of ~0
    (the paper's economic-zone objective over the default-preset RCIS: a slack of 0.001 at its
    corner ``c_A = 0.83 mol/L``, ``T = 345 K``).

    Example:
        >>> from plantsim.cstr import CSTR_SPEC
        >>> from plantsim.rewards import make_objective
        >>> R = Polytope.from_box(CSTR_SPEC.X)  # T down to 345 K: l_z = -2,700 at c_A = 1
        >>> suggest_r2(make_objective("economic-zone"), R, CSTR_SPEC)
        -3200.0
    """
    if not (math.isfinite(margin) and margin >= 0.0):
        raise ObjectiveError(f"margin must be finite and >= 0, got {margin}")
    c = check_objective(objective, region, spec, r2, raise_on_failure=False, **check_kw)
    return _suggest(c.min_r1, r2, margin)
