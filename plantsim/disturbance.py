"""Disturbance sequences ``w_k`` for closed-loop runs: ``disturbance(k, x, rng) -> w``.

A disturbance with ``needs_input = True`` is called ``disturbance(k, x, rng, u)`` with the input
the loop applies (:func:`controllers.closed_loop.run_closed_loop`): the adversaries, which pick
``w`` for that input.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plantsim.config import ConfigError
from plantsim.plant import BatchPlant
from plantsim.spec import Box, SpecError

__all__ = [
    "AdversarialDisturbance",
    "UniformDisturbance",
    "WorstCase",
    "WorstCaseConfig",
    "WorstCaseDisturbance",
]


@dataclass(frozen=True)
class UniformDisturbance:
    """``w_k`` drawn uniformly from the box ``W`` at every step (paper Sec. 6.2)."""

    W: Box

    def __call__(self, k: int, x: NDArray[np.float64], rng: np.random.Generator) -> NDArray:
        """A fresh sample of ``W``, shape ``(n_w,)``."""
        return rng.uniform(self.W.lo, self.W.hi)


class AdversarialDisturbance:
    """Each step, the ``w`` in ``W`` that a worst-case safety check says pushes ``x'`` furthest out
    of its set for the input actually applied (the check's ``w_worst``).

    The closed-loop runner calls it with the applied input (``needs_input``). ``check`` is any
    object with ``check(x, u) -> verdict`` whose ``w_worst`` has shape ``(1, n_w)`` — e.g. a
    robust check of :mod:`controllers.safety`; it is the supervisor's *model* of the worst case,
    evaluated again here (the plant still integrates the true nonlinear response to that ``w``).
    For the linearized checks this is the worst ``w`` *of the linearization*, which need not be
    the plant's (see :class:`WorstCaseDisturbance`).
    """

    needs_input = True

    def __init__(self, check: object, W: Box) -> None:
        self.check = check
        self.W = W

    def __call__(
        self, k: int, x: NDArray[np.float64], rng: np.random.Generator, u: NDArray[np.float64]
    ) -> NDArray:
        """The worst ``w`` ``(n_w,)`` for ``(x, u)``, clipped to ``W``."""
        w = np.asarray(self.check.check(x, u).w_worst, dtype=np.float64)[0]  # type: ignore[attr-defined]
        return np.clip(w, self.W.lo, self.W.hi)


@dataclass(frozen=True)
class WorstCaseConfig:
    """The search of :class:`WorstCaseDisturbance`: ``grid**n_w`` candidates (W's ``2**n_w``
    corners among them) in one batch step of the model, then ``rounds`` batch steps of
    ``starts * 2 * n_w * scales`` pattern points (CSTR: 25 + 2 x 16 = 57 model steps)."""

    grid: int = 5
    """Points per disturbance coordinate, ends included (>= 2; 5 for the CSTR: 25 candidates)."""
    starts: int = 2
    """Best candidates the local refinement starts from (>= 1)."""
    rounds: int = 2
    """Pattern-search rounds (>= 0; 0: corners and grid only)."""
    scales: int = 2
    """Step sizes per round (>= 1): ``h, h/2, ..., h/2**(scales-1)`` along each coordinate at
    once (the points a one-step-at-a-time pattern search that halves ``h`` would visit, in one
    batch); the first ``h`` is half the grid spacing, and a start that no pattern point
    improves goes on at ``h/2**scales``."""

    def __post_init__(self) -> None:
        for name, least in (("grid", 2), ("starts", 1), ("rounds", 0), ("scales", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < least:
                raise ConfigError(
                    f"WorstCaseConfig.{name} must be an integer >= {least}, got {v!r}"
                )


MAX_CANDIDATES = 100_000
"""Most grid candidates :class:`WorstCaseDisturbance` accepts (``grid**n_w``): one batch of FMU
instances each, so a larger grid is a configuration mistake, not a slow run."""


@dataclass(frozen=True)
class WorstCase:
    """The worst disturbance found for one ``(x, u)``.

    Attributes:
        w: the disturbance, shape ``(n_w,)``, in ``W``.
        margin: the margin of ``x_next`` (the given ``margin`` function's; the smallest found;
            for the checks' scaled margin, negative means outside the set).
        x_next: the model's next state at ``w``, shape ``(n_x,)``.
        evaluations: model steps spent (candidates plus refinement neighbours).
    """

    w: NDArray[np.float64]
    margin: float
    x_next: NDArray[np.float64]
    evaluations: int


class WorstCaseDisturbance:
    """Each step, the ``w`` in ``W`` that minimizes the margin of the *model's* next state
    ``x' = f(x, u, w)`` for the input actually applied: the plant's worst case, not a
    linearization's (compare :class:`AdversarialDisturbance`).

    The search (:class:`WorstCaseConfig`) evaluates every corner of ``W`` and a ``grid**n_w``
    grid (the corners are its extreme points) in one batch step of the model, then refines the
    ``starts`` best by a pattern search inside ``W``: each round evaluates ``±h_l e_j`` from
    every start for each coordinate ``j`` and each of ``scales`` step sizes ``h_l``, projected
    onto ``W``, all starts in one batch step; a start moves to its worst pattern point if that
    is worse than the start, otherwise it goes on with finer steps. The answer is the
    worst of everything evaluated, so it is **at least as bad as every corner and grid point of
    W by construction**; it is a local search, not a global maximum (the plant is not monotone
    in ``w`` in general). Deterministic: no random numbers, ties to the first candidate.

    Args:
        model: ``n -> BatchPlant``, fresh instances of the plant model (e.g.
            :meth:`plantsim.plant_config.ResolvedPlant.batch`: the plant's own FMU, so the
            prediction is the plant's next state bit for bit); called once per batch, never the
            loop's plant.
        W: the disturbance box (deviations, as ``Plant.step`` takes them).
        margin: ``z (n, n_x) -> (n,)``, the signed margin of next states to the set (lower is
            worse), e.g. ``functools.partial(controllers.safety.scaled_margin, region, spec)``:
            the checks' own definition, so "worst" means what the checks mean.
        config: the search.

    ``calls`` and ``seconds`` count the calls and their wall time (the per-step cost).

    Example:
        >>> from plantsim.cstr import CSTR_SPEC
        >>> from plantsim.fmu_plant import cstr_batch
        >>> hot = WorstCaseDisturbance(cstr_batch, CSTR_SPEC.W, lambda z: 355.0 - z[:, 1])
        >>> r = hot.worst([0.5, 350.0], [300.0])  # the hottest next state: a rich, hot feed
        >>> r.w.tolist(), r.evaluations
        ([0.1, 2.0], 57)
    """

    needs_input = True

    def __init__(
        self,
        model: Callable[[int], BatchPlant],
        W: Box,
        margin: Callable[[NDArray[np.float64]], NDArray[np.float64]],
        config: WorstCaseConfig | None = None,
    ) -> None:
        self.config = cfg = config or WorstCaseConfig()
        self.W = W
        self.margin = margin
        n_w = W.dim
        if cfg.grid**n_w > MAX_CANDIDATES:
            raise ConfigError(
                f"WorstCaseConfig.grid = {cfg.grid} gives {cfg.grid}**{n_w} = {cfg.grid**n_w:,} "
                f"candidates (at most {MAX_CANDIDATES:,}): use a smaller grid"
            )
        self._lo, self._hi = W.lo, W.hi
        self.candidates = _candidates(W, cfg.grid)
        """The corners of ``W`` (first) and the other grid points, ``(m, n_w)``, distinct."""
        dirs = np.concatenate([np.eye(n_w), -np.eye(n_w)])  # ±e_j
        self._pattern = np.concatenate([dirs * 0.5**level for level in range(cfg.scales)])
        """Pattern offsets in units of each start's ``h``, ``(2 n_w scales, n_w)``."""
        self._h0 = W.width / (cfg.grid - 1) / 2.0
        self._starts = min(cfg.starts, len(self.candidates))
        self._batch = _Bank(model(len(self.candidates)), n_w)
        n_refine = self._starts * len(self._pattern)
        self._refine = _Bank(model(n_refine), n_w) if cfg.rounds else None
        self.calls = 0
        self.seconds = 0.0

    def _evaluate(
        self, bank: _Bank, x: NDArray, u: NDArray, w: NDArray
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        z = bank.step(x, u, w)
        return z, np.asarray(self.margin(z), dtype=np.float64)

    def worst(self, x: Any, u: Any) -> WorstCase:
        """The worst ``w`` found for state ``x`` ``(n_x,)`` and input ``u`` ``(n_u,)``."""
        t0 = time.perf_counter()
        xa = np.asarray(x, dtype=np.float64).reshape(-1)
        ua = np.asarray(u, dtype=np.float64).reshape(-1)
        cfg = self.config
        C = self.candidates
        n_w = C.shape[1]
        z, m = self._evaluate(self._batch, xa, ua, C)
        i = int(np.argmin(m))
        best_w, best_m, best_z = C[i].copy(), float(m[i]), z[i].copy()
        evals = len(C)
        if self._refine is not None:  # pattern search from the best S, all in one batch
            S, lo, hi, pattern = self._starts, self._lo, self._hi, self._pattern
            first = np.argsort(m, kind="stable")[:S]
            P, mP = C[first], m[first].tolist()  # (fancy indexing copies)
            H = np.tile(self._h0, (S, 1))
            finer = 0.5**cfg.scales
            for _ in range(cfg.rounds):
                N = P[:, None, :] + pattern * H[:, None, :]  # (S, 2 n_w scales, n_w)
                np.maximum(N, lo, out=N)
                np.minimum(N, hi, out=N)  # projected onto W
                Nf = N.reshape(-1, n_w)
                zN, mN = self._evaluate(self._refine, xa, ua, Nf)
                evals += len(Nf)
                mN2 = mN.reshape(S, -1)
                for s, j in enumerate(mN2.argmin(axis=1).tolist()):
                    if mN2[s, j] < mP[s]:  # move to the worse point, the same steps
                        P[s], mP[s] = N[s, j], float(mN2[s, j])
                    else:  # none is worse: finer steps
                        H[s] *= finer
                k = int(mN.argmin())
                if mN[k] < best_m:
                    best_w, best_m, best_z = Nf[k].copy(), float(mN[k]), zN[k].copy()
        self.calls += 1
        self.seconds += time.perf_counter() - t0
        return WorstCase(best_w, best_m, best_z, evals)

    def __call__(
        self, k: int, x: NDArray[np.float64], rng: np.random.Generator, u: NDArray[np.float64]
    ) -> NDArray:
        """The worst ``w`` ``(n_w,)`` found for ``(x, u)`` (``k`` and ``rng`` unused)."""
        return self.worst(x, u).w

    def describe(self) -> dict[str, Any]:
        """A JSON-ready identity of the search."""
        cfg = self.config
        return {
            "kind": "worst_case_search",
            "W": self.W.to_dict(),
            "grid": cfg.grid,
            "starts": cfg.starts,
            "rounds": cfg.rounds,
            "scales": cfg.scales,
            "evaluations_per_step": len(self.candidates)
            + cfg.rounds * self._starts * len(self._pattern),
        }


class _Bank:
    """One batch of model instances, all reset to the same ``x`` and stepped with the same ``u``
    and one ``w`` each (the buffers kept between calls)."""

    def __init__(self, batch: BatchPlant, n_w: int) -> None:
        if batch.spec.n_w != n_w:
            raise SpecError(f"W has {n_w} coordinates, the model {batch.spec.n_w} disturbances")
        self.batch = batch
        # the search predicts from the loop's state, wherever it is (outside X included)
        batch.allow_outside = True  # type: ignore[attr-defined]
        self._x = np.empty((batch.n, batch.spec.n_x))
        self._u = np.empty((batch.n, batch.spec.n_u))

    def step(self, x: NDArray, u: NDArray, w: NDArray) -> NDArray[np.float64]:
        self._x[:] = x
        self._u[:] = u
        self.batch.reset(self._x)
        return self.batch.step(self._u, w)


def _candidates(W: Box, grid: int) -> NDArray[np.float64]:
    """W's corners, then the rest of the ``grid**n_w`` grid, without repeats (a degenerate
    coordinate, ``low == high``, repeats points)."""
    axes = [np.linspace(lo, hi, grid) for lo, hi in zip(W.low, W.high, strict=True)]
    mesh = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    pts = np.concatenate([W.vertices(), mesh])
    _, first = np.unique(pts, axis=0, return_index=True)
    return np.ascontiguousarray(pts[np.sort(first)])
