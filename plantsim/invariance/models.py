"""What the set computation needs from a plant model, and the paper's CSTR.

:class:`EnclosureModel` is the protocol (a batched right-hand side ``F(x, u, w)`` and sound
interval bounds of its Jacobians over boxes); :class:`CSTREnclosureModel` implements it for the
CSTR of paper Sec. 5.1 with exact interval Jacobians. A model that is not finite inside ``X``
raises :class:`ModelEvaluationError` during the enclosure pass.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from plantsim.cstr import CSTR_SPEC, CSTRParameters, cstr_rhs
from plantsim.errors import ModelEvaluationError
from plantsim.spec import PlantSpec

__all__ = ["CSTREnclosureModel", "EnclosureModel", "JacobianBounds", "ModelEvaluationError"]


@dataclass(frozen=True)
class JacobianBounds:
    """Elementwise bounds of the Jacobians of ``F`` over a batch of boxes.

    Attributes:
        jx_lo: lower bound of ``∂F/∂x``, shape ``(n, n_x, n_x)``.
        jx_hi: upper bound of ``∂F/∂x``, shape ``(n, n_x, n_x)``.
        ju_abs: bound of ``|∂F/∂u|``, shape ``(n, n_x, n_u)``.
        jw_abs: bound of ``|∂F/∂w|``, shape ``(n, n_x, n_w)``.
    """

    jx_lo: NDArray[np.float64]
    jx_hi: NDArray[np.float64]
    ju_abs: NDArray[np.float64]
    jw_abs: NDArray[np.float64]


class EnclosureModel(Protocol):
    """What the set computation needs from a plant model ``dx/dt = F(x, u, w)``.

    Attributes:
        spec: boxes ``X``, ``U``, ``W`` and the sampling time ``dt`` (min).
    """

    spec: PlantSpec

    def rhs(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``F(x, u, w)`` for batches of shapes ``(n, n_x)``, ``(n, n_u)``, ``(n, n_w)``."""
        ...

    def jacobian_bounds(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u_lo: NDArray[np.float64],
        u_hi: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> JacobianBounds:
        """Sound bounds of the Jacobians over ``[x_lo, x_hi] x [u_lo, u_hi] x [w_lo, w_hi]``
        (batches of shape ``(n, ·)``). Entries may be ``inf``/NaN where no bound exists; the pair
        is then rejected."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready identity of the model (name and parameters) for set hashes."""
        ...


@dataclass(frozen=True)
class CSTREnclosureModel:
    """The paper's CSTR (Sec. 5.1) as an :class:`EnclosureModel`, with exact interval Jacobians.

    The Jacobian entries are monotone in ``T`` for ``0 < T < E_R / 2`` (``k(T)`` and ``dk/dT``
    increase) and bilinear in ``c_A``, so their ranges over a box are exact up to round-off; boxes
    outside that temperature range get infinite bounds (the pair is rejected).

    Attributes:
        params: physical constants (paper Table 1).
        spec: the plant specification (boxes, ``dt``).
    """

    params: CSTRParameters = field(default_factory=CSTRParameters)
    spec: PlantSpec = CSTR_SPEC

    def rhs(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        return cstr_rhs(x, u, w, self.params)

    def jacobian_bounds(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u_lo: NDArray[np.float64],
        u_hi: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> JacobianBounds:
        p = self.params
        n = x_lo.shape[0]
        a = p.q / p.V
        g = p.minus_dH / (p.rho * p.cp)
        hc = p.UA / (p.V * p.rho * p.cp)
        cl, ch = x_lo[:, 0], x_hi[:, 0]
        Tl, Th = x_lo[:, 1], x_hi[:, 1]
        bad = ~((Tl > 0.0) & (Th < 0.5 * p.E_R))
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            kl = p.k0 * np.exp(-p.E_R / Tl)
            kh = p.k0 * np.exp(-p.E_R / Th)
            dl = kl * p.E_R / Tl**2
            dh = kh * p.E_R / Th**2
            # dk/dT * c_A over [dl, dh] x [cl, ch]: extremes at the corners (bilinear)
            prods = np.stack([dl * cl, dl * ch, dh * cl, dh * ch])
            pl, ph = prods.min(axis=0), prods.max(axis=0)
        lo = np.empty((n, 2, 2))
        hi = np.empty((n, 2, 2))
        lo[:, 0, 0], hi[:, 0, 0] = -a - kh, -a - kl
        lo[:, 0, 1], hi[:, 0, 1] = -ph, -pl
        lo[:, 1, 0], hi[:, 1, 0] = g * kl, g * kh
        lo[:, 1, 1], hi[:, 1, 1] = -a - hc + g * pl, -a - hc + g * ph
        lo[bad] = -np.inf
        hi[bad] = np.inf
        ju = np.zeros((n, 2, 1))
        ju[:, 1, 0] = hc
        jw = np.zeros((n, 2, 2))
        jw[:, 0, 0] = a
        jw[:, 1, 1] = a
        return JacobianBounds(lo, hi, ju, jw)

    def to_dict(self) -> dict[str, Any]:
        return {"model": "cstr", "params": self.params.to_dict()}
