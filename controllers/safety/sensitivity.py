"""The model the sound check runs on: :class:`SensitivityModel` and the paper CSTR's closed forms.

A :class:`SensitivityModel` is the set computation's enclosure model
(:class:`~plantsim.invariance.EnclosureModel`) plus point Jacobians, the spread of ``∂F/∂w`` over a
box and bounds of the second derivatives; :class:`CSTRSensitivityModel` gives them in closed form
for the paper's CSTR (the model the C sound check transcribes), a plant definition's
``DerivedSensitivityModel`` (:mod:`plantsim.plants.base`) from its expression graph.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from plantsim.cstr import CSTRParameters, cstr_jacobian
from plantsim.invariance import CSTREnclosureModel, EnclosureModel

__all__ = ["CSTRSensitivityModel", "SensitivityModel"]


@runtime_checkable
class SensitivityModel(EnclosureModel, Protocol):
    """An :class:`~plantsim.invariance.EnclosureModel` with what the sound check adds.

    Besides ``spec``, ``rhs``, ``jacobian_bounds`` and ``to_dict`` (the set computation's
    model), the sound check integrates the variational equation of the centre trajectory and
    bounds how much ``∂F/∂w`` varies over a box.
    """

    def point_jacobians(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(∂F/∂x, ∂F/∂w)`` at points, shapes ``(n, n_x, n_x)``, ``(n, n_x, n_w)``."""
        ...

    def disturbance_jacobian_spread(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """A bound on ``sup - inf`` of each entry of ``∂F/∂w`` over a box, ``(n, n_x, n_w)``."""
        ...

    def jacobian_variation(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Bounds of ``|∂(∂F/∂x)_ij / ∂x_k|`` and ``|∂(∂F/∂x)_ij / ∂w_l|`` over a box, shapes
        ``(n, n_x, n_x, n_x)`` and ``(n, n_x, n_x, n_w)``; ``inf`` where no bound exists."""
        ...


@dataclass(frozen=True)
class CSTRSensitivityModel(CSTREnclosureModel):
    """The paper's CSTR as a :class:`SensitivityModel`.

    The disturbance enters the right-hand side affinely with the constant Jacobian
    ``∂F/∂w = diag(q/V, q/V)`` (paper Sec. 5.1: ``w`` adds to ``c_Af`` and ``T_f``), so its
    spread over any box is exactly zero; point Jacobians are the closed-form
    :func:`plantsim.cstr.cstr_jacobian`.
    """

    params: CSTRParameters = field(default_factory=CSTRParameters)
    constant_disturbance_jacobian: ClassVar[bool] = True

    def point_jacobians(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        J_x, _, J_w = cstr_jacobian(x, self.params)
        return J_x, J_w

    def disturbance_jacobian_spread(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        return np.zeros((x_lo.shape[0], self.spec.n_x, self.spec.n_w))

    def jacobian_variation(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Second derivatives of the CSTR right-hand side, bounded over boxes.

        The only nonlinearity is the rate ``r = k(T) c_A``, ``k = k0 exp(-E_R / T)``: ``r_cc = 0``,
        ``r_cT = k'``, ``r_TT = k'' c_A`` with ``k' = k E_R / T²`` and
        ``k'' = k E_R / T³ (E_R / T - 2)``. On ``0 < T < (1/2 - √3/6) E_R`` (below ~1849 K for
        the paper's ``E_R``) both are positive and increasing (``(ln k'')' > 0`` there reduces to
        ``6 T² - 6 E_R T + E_R² > 0``), so their suprema are at the upper temperature bound;
        other boxes get ``inf``. ``∂F/∂x`` does not depend on ``w``.
        """
        p = self.params
        n = x_lo.shape[0]
        g = p.minus_dH / (p.rho * p.cp)
        Th = x_hi[:, 1]
        c_abs = np.maximum(np.abs(x_lo[:, 0]), np.abs(x_hi[:, 0]))
        ok = (x_lo[:, 1] > 0.0) & (Th < (0.5 - math.sqrt(3.0) / 6.0) * p.E_R)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            k = p.k0 * np.exp(-p.E_R / Th)
            k1 = k * p.E_R / Th**2
            k2c = k * p.E_R / Th**3 * (p.E_R / Th - 2.0) * c_abs
        Hx = np.zeros((n, 2, 2, 2))
        Hx[:, 0, 0, 1] = k1
        Hx[:, 0, 1, 0] = k1
        Hx[:, 0, 1, 1] = k2c
        Hx[:, 1, 0, 1] = g * k1
        Hx[:, 1, 1, 0] = g * k1
        Hx[:, 1, 1, 1] = g * k2c
        Hx[~ok] = np.inf
        return Hx, np.zeros((n, 2, 2, self.spec.n_w))
