"""A tight scipy reference for one sampling step of the CSTR, and the reference file built from it.

Every integrator that steps the plant or the model is checked against :func:`radau_step` (implicit
Radau IIA of order 5, analytic Jacobian, ``rtol = atol = 1e-12``) over the whole ``X x U x W``,
box corners included: at ``T = 355 K``, ``c_A = 1 mol/L`` and ``T_c = 315 K`` the reactor ignites
within one step (``T`` rises ~20 K), which is where fixed-step schemes fail (RK4 at
0.1 or 0.05 min diverges there; at 0.01 min it errs by up to 15 K — measured).

Regenerate the reference file (2000 random points plus the 32 corners) with::

    python -m plantsim.reference --n 2000 --seed 0 --out tests/data/radau_reference.csv

which also writes ``tests/data/radau_reference.json`` with the command, seed and tolerances.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import scipy
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

from plantsim.cstr import CSTR_SPEC, CSTRParameters, cstr_jacobian, cstr_rhs
from plantsim.errors import ReferenceSolverError
from plantsim.io import write_csv_atomic, write_json_atomic
from plantsim.spec import Box, PlantSpec

__all__ = [
    "REFERENCE_COLUMNS",
    "ReferenceSolverError",
    "corners_xuw",
    "radau_step",
    "reference_table",
    "sample_xuw",
    "with_corners",
    "main",
]

REFERENCE_COLUMNS = ("cA", "T", "Tc", "w_cAf", "w_Tf", "cA_next", "T_next")
"""Columns of the reference CSV: ``x`` (mol/L, K), ``u`` (K), ``w`` (mol/L, K), ``x_next``."""


def radau_step(
    x: ArrayLike,
    u: ArrayLike,
    w: ArrayLike | None = None,
    p: CSTRParameters | None = None,
    dt: float = 0.1,
    rtol: float = 1e-12,
    atol: float = 1e-12,
) -> NDArray[np.float64]:
    """The CSTR state after one step of ``dt`` under constant ``u`` and ``w``, by scipy's Radau.

    Args:
        x: state ``[c_A (mol/L), T (K)]``, shape ``(2,)``.
        u: input ``[T_c (K)]``, shape ``(1,)``.
        w: disturbance ``[w_cAf (mol/L), w_Tf (K)]``, shape ``(2,)``; zeros if None.
        p: physical parameters; the paper's (Table 1) if None.
        dt: step length (min).
        rtol: relative tolerance of the integrator.
        atol: absolute tolerance of the integrator (in the states' units).

    Returns:
        The next state, float64 of shape ``(2,)``.

    Raises:
        SpecError: ``x``, ``u`` or ``w`` has the wrong shape or is not finite.
        ReferenceSolverError: the integrator failed (its message is included).

    Example:
        >>> radau_step([0.5, 350.0], [300.0]).round(4)
        array([  0.5   , 349.9992])
    """
    p = p or CSTRParameters()
    xa = CSTR_SPEC.check_state(x)
    ua = CSTR_SPEC.check_input(u, in_box=False)
    wa = CSTR_SPEC.check_disturbance(w)
    sol = solve_ivp(
        lambda _t, s: cstr_rhs(s, ua, wa, p),
        (0.0, float(dt)),
        xa,
        method="Radau",
        rtol=rtol,
        atol=atol,
        jac=lambda _t, s: cstr_jacobian(s, p)[0],
    )
    if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
        raise ReferenceSolverError(
            f"Radau failed for x = {xa.tolist()}, u = {ua.tolist()}, w = {wa.tolist()}, "
            f"dt = {dt}: {sol.message}"
        )
    return np.asarray(sol.y[:, -1], dtype=np.float64)


def _xuw_box(spec: PlantSpec) -> Box:
    return Box(spec.X.low + spec.U.low + spec.W.low, spec.X.high + spec.U.high + spec.W.high)


def _split(
    Z: NDArray[np.float64], spec: PlantSpec
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    i, j = spec.n_x, spec.n_x + spec.n_u
    return Z[:, :i].copy(), Z[:, i:j].copy(), Z[:, j:].copy()


def sample_xuw(
    rng: np.random.Generator, n: int, spec: PlantSpec = CSTR_SPEC
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``n`` points drawn uniformly from ``X x U x W``.

    Returns:
        ``(X, U, W)`` of shapes ``(n, n_x)``, ``(n, n_u)``, ``(n, n_w)``.
    """
    return _split(_xuw_box(spec).sample(rng, n), spec)


def corners_xuw(
    spec: PlantSpec = CSTR_SPEC,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """All ``2**(n_x + n_u + n_w)`` corners of ``X x U x W`` (32 for the CSTR) as ``(X, U, W)``.

    The corners contain the ignition cases (``T = 355 K``, ``c_A = 1``, ``T_c = 315 K``).
    """
    return _split(_xuw_box(spec).vertices(), spec)


def with_corners(
    X: ArrayLike, U: ArrayLike, W: ArrayLike, spec: PlantSpec = CSTR_SPEC
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(X, U, W)`` with the corners of ``X x U x W`` appended (after the given rows)."""
    Xc, Uc, Wc = corners_xuw(spec)
    return (
        np.concatenate([np.asarray(X, dtype=np.float64).reshape(-1, spec.n_x), Xc]),
        np.concatenate([np.asarray(U, dtype=np.float64).reshape(-1, spec.n_u), Uc]),
        np.concatenate([np.asarray(W, dtype=np.float64).reshape(-1, spec.n_w), Wc]),
    )


def reference_table(
    n: int, seed: int, *, dt: float = CSTR_SPEC.dt, rtol: float = 1e-12, atol: float = 1e-12
) -> NDArray[np.float64]:
    """Rows ``[x, u, w, x_next]`` (:data:`REFERENCE_COLUMNS`): ``n`` random points, then corners.

    Args:
        n: number of random points (uniform over ``X x U x W``, ``numpy.random.default_rng(seed)``).
        seed: seed of the generator.
        dt: step length (min).
        rtol: relative tolerance of :func:`radau_step`.
        atol: absolute tolerance of :func:`radau_step`.

    Returns:
        Array of shape ``(n + 32, 7)``.
    """
    X, U, W = with_corners(*sample_xuw(np.random.default_rng(seed), n))
    X_next = np.array(
        [radau_step(x, u, w, dt=dt, rtol=rtol, atol=atol) for x, u, w in zip(X, U, W, strict=True)]
    )
    return np.hstack([X, U, W, X_next])


def main(argv: Sequence[str] | None = None) -> Path:
    """CLI: write the reference CSV and a sibling JSON describing how it was made.

    Returns:
        Path of the CSV written.
    """
    ap = argparse.ArgumentParser(prog="python -m plantsim.reference", description=__doc__)
    ap.add_argument("--n", type=int, default=2000, help="number of random points (plus corners)")
    ap.add_argument("--seed", type=int, default=0, help="seed of numpy.random.default_rng")
    ap.add_argument("--rtol", type=float, default=1e-12, help="Radau relative tolerance")
    ap.add_argument("--atol", type=float, default=1e-12, help="Radau absolute tolerance")
    ap.add_argument("--out", type=Path, default=Path("tests/data/radau_reference.csv"))
    args = ap.parse_args(argv)
    if args.n < 0:
        ap.error(f"--n must be >= 0, got {args.n}")

    table = reference_table(args.n, args.seed, rtol=args.rtol, atol=args.atol)
    out = write_csv_atomic(args.out, REFERENCE_COLUMNS, table.tolist())
    command = (
        f"python -m plantsim.reference --n {args.n} --seed {args.seed} "
        f"--rtol {args.rtol!r} --atol {args.atol!r} --out {args.out.as_posix()}"
    )
    write_json_atomic(
        out.with_suffix(".json"),
        {
            "command": command,
            "n_random": args.n,
            "n_corners": len(table) - args.n,
            "seed": args.seed,
            "sampling": "numpy.random.default_rng(seed).uniform over X x U x W, then the corners",
            "method": "scipy.integrate.solve_ivp Radau, analytic Jacobian",
            "rtol": args.rtol,
            "atol": args.atol,
            "dt_min": CSTR_SPEC.dt,
            "parameters": CSTRParameters().to_dict(),
            "columns": list(REFERENCE_COLUMNS),
            "versions": {"numpy": np.__version__, "scipy": scipy.__version__},
        },
    )
    return out


if __name__ == "__main__":
    print(main(sys.argv[1:]))
