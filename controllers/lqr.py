"""A saturated discrete-time LQR around a steady state: the first backup-controller candidate.

The gain comes from python-control's ``dlqr`` on the one-step map's Jacobians (``Ad``, ``Bd``) of
the CasADi model at the steady state — the discrete design matches the sampled loop (zero-order hold
over ``dt``) exactly, where a continuous design would be an approximation::

    u = clip(u_s - K (x - x_s), U)

No invariance is claimed: with saturation the LQR stabilizes a neighbourhood of ``x_s`` only. The
invariant sets (``plantsim.invariance``) give the guarantees.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.config import ConfigError

if TYPE_CHECKING:
    from plantsim.model import CasadiModel

__all__ = ["LQRConfig", "LQRController", "default_lqr_config"]


@dataclass(frozen=True)
class LQRConfig:
    """Weights and operating point of the LQR (Bryson's rule: weight = 1 / acceptable deviation²).

    Attributes:
        state_scale: acceptable deviation of each state, in its unit (CSTR: mol/L, K); the state
            weight is ``Q = diag(1 / state_scale**2)``.
        input_scale: acceptable deviation of each input, in its unit (CSTR: K);
            ``R = diag(1 / input_scale**2)``.
        operating_point: the steady state to regulate to, given by ``n_u`` fixed state/input
            values by name (CSTR: ``{"T": 350.0}`` fixes the reactor temperature, K); the model
            solves for the rest.
    """

    state_scale: tuple[float, ...] = (0.05, 1.0)
    input_scale: tuple[float, ...] = (5.0,)
    operating_point: tuple[tuple[str, float], ...] = (("T", 350.0),)

    def __post_init__(self) -> None:
        for name in ("state_scale", "input_scale"):
            vals = getattr(self, name)
            if not vals or any(not np.isfinite(v) or v <= 0 for v in vals):
                raise ConfigError(f"LQRConfig.{name} must be positive finite numbers, got {vals}")


class LQRController:
    """``u = clip(u_s - K (x - x_s), U)`` with ``K`` from ``control.dlqr``.

    Args:
        model: the controllers' model (its spec gives U and the names).
        config: weights and operating point.

    Attributes:
        K: feedback gain, shape ``(n_u, n_x)``.
        x_s: steady state, shape ``(n_x,)``.
        u_s: steady input, shape ``(n_u,)``.
        closed_loop_poles: eigenvalues of ``Ad - Bd K`` (inside the unit circle).

    Example:
        >>> from plantsim.model import cstr_model
        >>> lqr = LQRController(cstr_model())
        >>> float(lqr.act(lqr.x_s)[0]) == float(lqr.u_s[0])
        True
    """

    def __init__(self, model: CasadiModel, config: LQRConfig | None = None) -> None:
        self.config = config or LQRConfig()
        spec = model.spec
        if len(self.config.state_scale) != spec.n_x:
            raise ConfigError(
                f"LQRConfig.state_scale needs {spec.n_x} values for {spec.state_names}, "
                f"got {self.config.state_scale}"
            )
        if len(self.config.input_scale) != spec.n_u:
            raise ConfigError(
                f"LQRConfig.input_scale needs {spec.n_u} values for {spec.input_names}, "
                f"got {self.config.input_scale}"
            )
        self.spec = spec
        self.x_s, self.u_s = model.steady_state(dict(self.config.operating_point))
        if not spec.U.contains(self.u_s):
            raise ConfigError(
                f"the operating point {dict(self.config.operating_point)} needs input "
                f"{self.u_s.tolist()}, outside U = [{spec.U.low}, {spec.U.high}]"
            )
        Ad, Bd, _ = model.jacobians(self.x_s, self.u_s)
        Q = np.diag(1.0 / np.asarray(self.config.state_scale) ** 2)
        R = np.diag(1.0 / np.asarray(self.config.input_scale) ** 2)
        import control  # python-control: imported when an LQR is designed

        K, _, poles = control.dlqr(Ad, Bd, Q, R)
        self.K = np.asarray(K, dtype=np.float64)
        self.closed_loop_poles = np.asarray(poles)
        self._lo, self._hi = spec.U.lo, spec.U.hi

    def act(self, x: ArrayLike) -> NDArray[np.float64]:
        """Saturated LQR input at state ``x`` (shape ``(n_x,)``); raises on a non-finite state."""
        xa = self.spec.check_state(x)
        return np.clip(self.u_s - self.K @ (xa - self.x_s), self._lo, self._hi)


def default_lqr_config(plant: Any) -> LQRConfig:
    """The LQR settings of a plant (a :class:`~plantsim.plants.PlantDefinition`, or a spec: the
    registered definition of that name), from its
    :class:`~plantsim.plants.defaults.PlantDefaults`; what they leave out: Bryson weights of 10%
    of X's widths and a sixth of U's, regulating to the steady state with every input at the
    centre of U (check that it lies in X: :class:`LQRController` does not).

    Example:
        >>> from plantsim.cstr import CSTR_SPEC
        >>> default_lqr_config(CSTR_SPEC) == LQRConfig()
        True
    """
    from plantsim.plants import definition_for

    defn = definition_for(plant)
    spec = defn.spec if defn is not None else plant
    d = defn.defaults if defn is not None else None
    return LQRConfig(
        state_scale=(d and d.lqr_state_scale) or tuple(float(v) for v in 0.1 * spec.X.width),
        input_scale=(d and d.lqr_input_scale) or tuple(float(v) for v in spec.U.width / 6.0),
        operating_point=(d and d.lqr_operating_point)
        or tuple((n, float(v)) for n, v in zip(spec.input_names, spec.U.center, strict=True)),
    )
