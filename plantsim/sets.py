"""Convex polytopes ``{x : A x <= b}``: membership, violation, vertices, volume, sampling.

A :class:`Polytope` is the shape the invariant sets are stored in (paper Sec. 3.1: the CIS is
written ``R = {x : A x <= b}``) and the object the environments and the supervisor test states
against. Everything is plain numpy, plus scipy's LP solver (HiGHS) for bounding boxes and
emptiness, and ``scipy.spatial.ConvexHull`` for volumes above two dimensions.

Arrays follow the project convention: float64, batch-first, a point of shape ``(n_x,)`` or a
batch of shape ``(n, n_x)``.

Example:
    >>> from plantsim.spec import Box
    >>> P = Polytope.from_box(Box((0.0, 0.0), (2.0, 1.0)))
    >>> P.contains([1.0, 0.5]), P.area()
    (True, 2.0)
    >>> float(P.max_violation([3.0, 0.5]))
    1.0
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.errors import EmptySetError, PolytopeError
from plantsim.spec import Box

__all__ = ["Polytope", "PolytopeError", "EmptySetError"]


class Polytope:
    """The convex polytope ``{x : A x <= b}`` (H-representation).

    The arrays are copied, converted to float64 and made read-only, so a polytope is immutable.
    Rows are kept as given (no normalisation); :meth:`normalized` gives unit-norm rows, for which
    :meth:`max_violation` is a signed distance (exact inside, a lower bound on it outside).

    Args:
        A: facet normals, shape ``(m, n_x)``; ``m >= 1``, all entries finite.
        b: offsets, shape ``(m,)``; all entries finite.

    Raises:
        PolytopeError: on wrong shapes, non-finite entries or an all-zero row.
    """

    __slots__ = ("_A", "_b")

    def __init__(self, A: ArrayLike, b: ArrayLike) -> None:
        Aa = np.array(A, dtype=np.float64)
        ba = np.array(b, dtype=np.float64)
        if Aa.ndim != 2 or Aa.shape[0] < 1 or Aa.shape[1] < 1:
            raise PolytopeError(f"A must have shape (m, n_x) with m, n_x >= 1, got {Aa.shape}")
        if ba.shape != (Aa.shape[0],):
            raise PolytopeError(f"b must have shape ({Aa.shape[0]},) to match A, got {ba.shape}")
        if not np.all(np.isfinite(Aa)):
            raise PolytopeError("A has non-finite entries")
        if not np.all(np.isfinite(ba)):
            raise PolytopeError("b has non-finite entries")
        zero = np.flatnonzero(~np.any(Aa != 0.0, axis=1))
        if zero.size:
            raise PolytopeError(f"row {int(zero[0])} of A is all zeros (no facet normal)")
        Aa.setflags(write=False)
        ba.setflags(write=False)
        self._A = Aa
        self._b = ba

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_box(cls, box: Box) -> Polytope:
        """The box ``low <= x <= high`` as ``2 n_x`` half-spaces (``+e_i`` rows, then ``-e_i``)."""
        n = box.dim
        A = np.vstack([np.eye(n), -np.eye(n)])
        b = np.concatenate([box.hi, -box.lo])
        return cls(A, b)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Polytope:
        """Inverse of :meth:`to_dict`; raises :class:`PolytopeError` on a malformed mapping."""
        if not isinstance(data, dict) or set(data) - {"A", "b"} or not {"A", "b"} <= set(data):
            keys = sorted(data) if isinstance(data, dict) else type(data).__name__
            raise PolytopeError(f"a polytope needs exactly the keys 'A' and 'b', got {keys}")
        try:
            return cls(data["A"], data["b"])
        except (TypeError, ValueError) as e:
            if isinstance(e, PolytopeError):
                raise
            raise PolytopeError(f"polytope A/b are not numeric arrays: {e}") from e

    def to_dict(self) -> dict[str, list[Any]]:
        """JSON-ready form ``{"A": [[...], ...], "b": [...]}`` (floats round-trip exactly)."""
        return {"A": self._A.tolist(), "b": self._b.tolist()}

    # ------------------------------------------------------------------ basic properties
    @property
    def A(self) -> NDArray[np.float64]:
        """Facet normals, shape ``(m, n_x)`` (read-only)."""
        return self._A

    @property
    def b(self) -> NDArray[np.float64]:
        """Offsets, shape ``(m,)`` (read-only)."""
        return self._b

    @property
    def dim(self) -> int:
        """Dimension ``n_x`` of the space."""
        return int(self._A.shape[1])

    @property
    def n_constraints(self) -> int:
        """Number ``m`` of half-spaces."""
        return int(self._A.shape[0])

    def __repr__(self) -> str:
        return f"Polytope(m={self.n_constraints}, n_x={self.dim})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Polytope):
            return NotImplemented
        return np.array_equal(self._A, other._A) and np.array_equal(self._b, other._b)

    def __hash__(self) -> int:
        return hash((self._A.tobytes(), self._b.tobytes(), self._A.shape))

    # ------------------------------------------------------------------ membership
    def _points(self, x: ArrayLike) -> NDArray[np.float64]:
        xa = np.asarray(x, dtype=np.float64)
        if xa.ndim not in (1, 2) or xa.shape[-1] != self.dim:
            raise PolytopeError(
                f"points must have shape ({self.dim},) or (n, {self.dim}), got {xa.shape}"
            )
        return xa

    def max_violation(self, x: ArrayLike) -> Any:
        """``max_i (A_i x - b_i)``: ``<= 0`` inside, ``> 0`` outside.

        A float for one point of shape ``(n_x,)``, an array of shape ``(n,)`` for a batch. A point
        with a NaN coordinate gets NaN (it is neither inside nor outside).
        """
        xa = self._points(x)
        v = np.max(xa @ self._A.T - self._b, axis=-1)
        return float(v) if xa.ndim == 1 else v

    def contains(self, x: ArrayLike, tol: float = 0.0) -> Any:
        """Whether ``A x <= b + tol`` holds; a bool for one point, a bool array for a batch.

        NaN coordinates give ``False``.
        """
        xa = self._points(x)
        inside = np.all(xa @ self._A.T <= self._b + tol, axis=-1)
        return bool(inside) if xa.ndim == 1 else inside

    # ------------------------------------------------------------------ derived polytopes
    def normalized(self) -> Polytope:
        """The same set with unit-norm rows (``max_violation`` becomes a signed distance)."""
        nrm = np.linalg.norm(self._A, axis=1)
        return Polytope(self._A / nrm[:, None], self._b / nrm)

    def intersect(self, other: Polytope | Box) -> Polytope:
        """The intersection with another polytope or a box (constraints stacked, none dropped)."""
        o = Polytope.from_box(other) if isinstance(other, Box) else other
        if o.dim != self.dim:
            raise PolytopeError(f"cannot intersect a {self.dim}-D polytope with a {o.dim}-D set")
        return Polytope(np.vstack([self._A, o.A]), np.concatenate([self._b, o.b]))

    def shrink(self, margin: float) -> Polytope:
        """Move every facet inwards by the Euclidean distance ``margin`` (negative: outwards)."""
        if not math.isfinite(margin):
            raise PolytopeError(f"margin must be finite, got {margin}")
        nrm = np.linalg.norm(self._A, axis=1)
        return Polytope(self._A, self._b - margin * nrm)

    # ------------------------------------------------------------------ geometry
    def _lp_extent(self, c: NDArray[np.float64]) -> float | None:
        """``max c.x`` over the polytope; None if unbounded; raises EmptySetError if infeasible."""
        from scipy.optimize import linprog

        res = linprog(-c, A_ub=self._A, b_ub=self._b, bounds=[(None, None)] * self.dim)
        if res.status == 2:
            raise EmptySetError("the polytope is empty")
        if res.status == 3:
            return None
        if res.status != 0:
            raise PolytopeError(f"LP for the polytope's extent failed: {res.message}")
        return float(-res.fun)

    def chebyshev_center(self) -> tuple[NDArray[np.float64], float]:
        """Centre and radius of the largest ball inside the polytope.

        Raises:
            EmptySetError: if the polytope is empty.
            PolytopeError: if it is unbounded (the ball can grow without limit).
        """
        from scipy.optimize import linprog

        nrm = np.linalg.norm(self._A, axis=1)
        c = np.zeros(self.dim + 1)
        c[-1] = -1.0
        A_ub = np.hstack([self._A, nrm[:, None]])
        bounds = [(None, None)] * self.dim + [(None, None)]
        res = linprog(c, A_ub=A_ub, b_ub=self._b, bounds=bounds)
        if res.status == 3:
            raise PolytopeError("the polytope is unbounded: no Chebyshev centre")
        if res.status != 0:
            raise PolytopeError(f"Chebyshev-centre LP failed: {res.message}")
        r = float(res.x[-1])
        if r < 0.0:
            raise EmptySetError("the polytope is empty")
        return np.asarray(res.x[:-1], dtype=np.float64), r

    def is_empty(self) -> bool:
        """True if no point satisfies ``A x <= b`` (a single point or a lower-dimensional set is
        not empty)."""
        try:
            self._lp_extent(np.zeros(self.dim))
        except EmptySetError:
            return True
        return False

    def bounding_box(self) -> Box:
        """The smallest axis-aligned box containing the polytope (2 LPs per coordinate).

        Raises:
            EmptySetError: if the polytope is empty.
            PolytopeError: if it is unbounded.
        """
        lo, hi = [], []
        for i in range(self.dim):
            e = np.zeros(self.dim)
            e[i] = 1.0
            up = self._lp_extent(e)
            down = self._lp_extent(-e)
            if up is None or down is None:
                raise PolytopeError(f"the polytope is unbounded along coordinate {i}")
            hi.append(up)
            lo.append(-down)
        # LP round-off can put hi a hair below lo for a flat polytope.
        return Box(tuple(lo), tuple(max(h, v) for h, v in zip(hi, lo, strict=True)))

    def vertices(self, tol: float = 1e-9) -> NDArray[np.float64]:
        """The vertices, shape ``(k, n_x)``; ``(0, n_x)`` if the polytope is empty.

        Enumerates every choice of ``n_x`` constraints (fine for the few tens of facets used here).
        In 2-D the vertices come in counter-clockwise order. ``tol`` is the feasibility tolerance
        relative to the row norms and the duplicate-merging distance.

        Raises:
            PolytopeError: if the polytope is non-empty but unbounded.
        """
        n, m = self.dim, self.n_constraints
        if self.is_empty():
            return np.empty((0, n))
        self.bounding_box()  # raises if unbounded
        nP = self.normalized()
        A, b = nP.A, nP.b
        scale = max(1.0, float(np.max(np.abs(b))))
        pts = []
        if n == 1:
            pts = [np.array([b[i] / A[i, 0]]) for i in range(m)]
        else:
            for idx in itertools.combinations(range(m), n):
                sub = A[list(idx)]
                if abs(np.linalg.det(sub)) < 1e-12:
                    continue
                pts.append(np.linalg.solve(sub, b[list(idx)]))
        if not pts:
            return np.empty((0, n))
        P = np.array(pts)
        P = P[np.all(P @ A.T <= b + tol * scale, axis=1)]
        # merge duplicates (degenerate vertices where more than n facets meet)
        uniq: list[NDArray[np.float64]] = []
        for p in P:
            if not any(np.linalg.norm(p - q) <= tol * scale for q in uniq):
                uniq.append(p)
        V = np.array(uniq).reshape(-1, n) + 0.0  # + 0.0 turns -0.0 into 0.0
        if n == 2 and len(V) > 2:
            c = V.mean(axis=0)
            V = V[np.argsort(np.arctan2(V[:, 1] - c[1], V[:, 0] - c[0]))]
        return V

    def volume(self) -> float:
        """Lebesgue measure (length in 1-D, area in 2-D); 0 for an empty or flat polytope."""
        V = self.vertices()
        n = self.dim
        if len(V) <= n:
            return 0.0
        if n == 1:
            return float(V.max() - V.min())
        if n == 2:
            x, y = V[:, 0], V[:, 1]
            return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
        from scipy.spatial import ConvexHull, QhullError

        try:
            return float(ConvexHull(V).volume)
        except QhullError:
            return 0.0

    def area(self) -> float:
        """Area of a 2-D polytope (alias of :meth:`volume`)."""
        if self.dim != 2:
            raise PolytopeError(
                f"area() is for 2-D polytopes; this one is {self.dim}-D, use volume()"
            )
        return self.volume()

    def remove_redundant(self) -> Polytope:
        """The same set with redundant half-spaces dropped (one LP per row)."""
        from scipy.optimize import linprog

        if self.is_empty():
            raise EmptySetError("cannot reduce an empty polytope")
        keep = np.ones(self.n_constraints, dtype=bool)
        for i in range(self.n_constraints):
            others = keep.copy()
            others[i] = False
            if not others.any():
                continue
            res = linprog(
                -self._A[i],
                A_ub=self._A[others],
                b_ub=self._b[others],
                bounds=[(None, None)] * self.dim,
            )
            # row i is redundant if the others alone already keep A_i x <= b_i
            if res.status == 0 and -res.fun <= self._b[i] + 1e-12 * max(1.0, abs(self._b[i])):
                keep[i] = False
        return Polytope(self._A[keep], self._b[keep])

    # ------------------------------------------------------------------ sampling
    def sample(
        self, rng: np.random.Generator, n: int, *, max_batches: int = 1000
    ) -> NDArray[np.float64]:
        """``n`` points drawn uniformly from the polytope, shape ``(n, n_x)``.

        Rejection sampling from the bounding box, so the draw is exactly uniform.

        Args:
            rng: a seeded generator (no global random state).
            n: number of points, ``>= 0``.
            max_batches: give up after this many rejection rounds (a nearly flat polytope).

        Raises:
            EmptySetError: if the polytope is empty or has (numerically) no volume.
        """
        if n < 0:
            raise PolytopeError(f"n must be >= 0, got {n}")
        box = self.bounding_box()  # raises EmptySetError when empty
        if n == 0:
            return np.empty((0, self.dim))
        if np.any(box.width <= 0.0):
            raise EmptySetError("the polytope is flat (zero width): cannot sample uniformly")
        out: list[NDArray[np.float64]] = []
        got = 0
        batch = max(64, 2 * n)
        for _ in range(max_batches):
            cand = box.sample(rng, batch)
            cand = cand[self.contains(cand)]
            out.append(cand)
            got += len(cand)
            if got >= n:
                return np.concatenate(out)[:n]
        raise EmptySetError(
            f"rejection sampling found only {got} of {n} points in {max_batches} rounds: "
            "the polytope is (nearly) flat"
        )
