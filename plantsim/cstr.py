"""The paper's CSTR (Sec. 5.1, Table 1): parameters, specification and a numpy right-hand side.

States ``x = [c_A (mol/L), T (K)]``, input ``u = T_c (K)``, additive disturbance
``w = [w_cAf (mol/L), w_Tf (K)]`` on the feed concentration and temperature::

    dc_A/dt = q/V (c_Af + w1 - c_A) - k0 exp(-E/(R T)) c_A
    dT/dt   = q/V (T_f + w2 - T) + (-dH)/(rho c_p) k0 exp(-E/(R T)) c_A + UA/(V rho c_p) (T_c - T)

The same equations are written three times on purpose — in C (the FMU, ``fmu/cstr/cstr.c``), in
CasADi (:mod:`plantsim.model`) and here in numpy (the reference for checks) — and tests prove they
agree.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.spec import Box, PlantSpec

__all__ = ["CSTRParameters", "CSTR_SPEC", "cstr_rhs", "cstr_jacobian", "CSTR_FMU_PARAMETERS"]


@dataclass(frozen=True)
class CSTRParameters:
    """Physical constants of the CSTR (paper Table 1). Field names are the FMU's parameter names."""

    q: float = 100.0
    """Feed and outlet flow rate (L/min)."""
    V: float = 100.0
    """Reactor volume (L)."""
    k0: float = 7.2e10
    """Arrhenius pre-exponential factor (1/min)."""
    E_R: float = 8750.0
    """Activation energy over the gas constant, E/R (K)."""
    minus_dH: float = 5.0e4
    """Heat of reaction with its sign flipped, -dH (J/mol); positive: exothermic."""
    rho: float = 1000.0
    """Density of the mixture (g/L)."""
    cp: float = 0.239
    """Heat capacity of the mixture (J/(g K))."""
    UA: float = 5.0e4
    """Heat transfer coefficient times area of the jacket (J/(min K))."""
    cAf: float = 1.0
    """Nominal feed concentration (mol/L); the disturbance w1 adds to it."""
    Tf: float = 350.0
    """Nominal feed temperature (K); the disturbance w2 adds to it."""

    def to_dict(self) -> dict[str, float]:
        """JSON-ready form."""
        return asdict(self)


# Names of the FMU parameters that correspond to CSTRParameters fields (cAf and Tf are FMU inputs).
CSTR_FMU_PARAMETERS = ("q", "V", "k0", "E_R", "minus_dH", "rho", "cp", "UA")

CSTR_SPEC = PlantSpec(
    name="cstr",
    state_names=("cA", "T"),
    state_units=("mol/L", "K"),
    input_names=("Tc",),
    input_units=("K",),
    disturbance_names=("cAf", "Tf"),
    disturbance_units=("mol/L", "K"),
    X=Box((0.0, 345.0), (1.0, 355.0)),  # paper eqs. (cstrcon1)-(cstrcon2)
    U=Box((285.0,), (315.0,)),
    W=Box((-0.1, -2.0), (0.1, 2.0)),  # |w| <= [0.1, 2.0], paper Sec. 6
    dt=0.1,  # 0.1 min = 6 s, paper Sec. 6.3
)


def cstr_rhs(
    x: ArrayLike, u: ArrayLike, w: ArrayLike | None = None, p: CSTRParameters | None = None
) -> NDArray[np.float64]:
    """Time derivative ``dx/dt`` (per min) of states ``x``, shape ``(n_x,)`` or ``(n, n_x)``.

    ``u`` has shape ``(n_u,)`` or ``(n, n_u)``; ``w`` ``(n_w,)`` or ``(n, n_w)``, zeros if None.

    Example:
        >>> cstr_rhs([0.8, 350.0], [300.0]).round(3)
        array([-0.6 , 62.75])
    """
    p = p or CSTRParameters()
    xa = np.asarray(x, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    wa = np.zeros(xa.shape) if w is None else np.asarray(w, dtype=np.float64)
    cA, T = xa[..., 0], xa[..., 1]
    Tc = ua[..., 0]
    rate = p.k0 * np.exp(-p.E_R / T) * cA
    d_cA = p.q / p.V * (p.cAf + wa[..., 0] - cA) - rate
    d_T = (
        p.q / p.V * (p.Tf + wa[..., 1] - T)
        + p.minus_dH / (p.rho * p.cp) * rate
        + p.UA / (p.V * p.rho * p.cp) * (Tc - T)
    )
    return np.stack([d_cA, d_T], axis=-1)


def cstr_jacobian(
    x: ArrayLike, p: CSTRParameters | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Jacobians of :func:`cstr_rhs` w.r.t. ``x``, ``u`` and ``w`` at ``x`` (free of u and w).

    Returns:
        ``(J_x, J_u, J_w)`` of shapes ``(..., 2, 2)``, ``(..., 2, 1)``, ``(..., 2, 2)``.
    """
    p = p or CSTRParameters()
    xa = np.asarray(x, dtype=np.float64)
    cA, T = xa[..., 0], xa[..., 1]
    k = p.k0 * np.exp(-p.E_R / T)
    dk_dT = k * p.E_R / T**2
    a = p.q / p.V
    g = p.minus_dH / (p.rho * p.cp)
    h = p.UA / (p.V * p.rho * p.cp)
    J_x = np.empty(xa.shape[:-1] + (2, 2))
    J_x[..., 0, 0] = -a - k
    J_x[..., 0, 1] = -dk_dT * cA
    J_x[..., 1, 0] = g * k
    J_x[..., 1, 1] = -a + g * dk_dT * cA - h
    J_u = np.zeros(xa.shape[:-1] + (2, 1))
    J_u[..., 1, 0] = h
    J_w = np.zeros(xa.shape[:-1] + (2, 2))
    J_w[..., 0, 0] = a
    J_w[..., 1, 1] = a
    return J_x, J_u, J_w
