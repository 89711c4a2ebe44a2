"""The controllers' model of a plant in CasADi: right-hand side, one-step map, steady states.

The model is what the controller *believes* (nominal parameters, ``w = 0`` or a chosen worst case);
the plant is what really happens (ARCHITECTURE.md, "the closed loop").
:class:`CasadiModel` is generic over any plant given by a :class:`~plantsim.spec.PlantSpec`
and a symbolic right-hand side
``dx/dt = f(x, u, w)``; :func:`cstr_model` builds the paper's CSTR (Sec. 5.1).

The one-step map ``x' = F(x, u, w)`` integrates ``f`` over one sampling time ``dt`` with constant
``u`` and ``w`` by CVODES (variable-order BDF). Tolerances are tight by default because the CSTR
ignites within one step from parts of ``X x U x W`` (``T`` can run away by ~190 K), where the end
state is very sensitive to the integration error; tests check ``F`` against the scipy Radau
reference of :mod:`plantsim.reference` over the whole box, corners included.

Numeric methods take and return float64 numpy arrays, batch-first; inputs are validated through the
spec (shape, finiteness, ``u`` in ``U``) and errors name the offending value.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.config import ConfigError, from_dict
from plantsim.cstr import CSTR_SPEC, CSTRParameters
from plantsim.errors import ModelError
from plantsim.spec import PlantSpec, SpecError

__all__ = [
    "CasadiModel",
    "IntegratorSettings",
    "Linearization",
    "ModelError",
    "cstr_model",
    "cstr_rhs_symbolic",
]

SymbolicRHS = Callable[[Any, Any, Any], Any]
"""``(x, u, w) -> dx/dt`` on CasADi symbols (SX or MX) of shapes ``(n_x,1), (n_u,1), (n_w,1)``."""

_MAX_CACHED_MAPS = 8


@dataclass(frozen=True)
class IntegratorSettings:
    """Settings of the CVODES integrator behind the one-step map.

    The defaults keep the one-step map within ~2e-6 K of a Radau reference (``rtol = 1e-12``) over
    the CSTR's whole ``X x U x W``, including the runaway (ignition) cases. Looser is faster but
    less accurate there: at ``1e-12`` the worst error is ~1.5e-5 K, at ``1e-10`` ~7e-4 K, at
    ``1e-8`` ~0.05 K (measured on random points plus corners).
    """

    reltol: float = 1e-13
    """Relative tolerance (dimensionless)."""
    abstol: float = 1e-13
    """Absolute tolerance, in the units of each state."""
    max_num_steps: int = 100_000
    """Maximum number of internal steps within one sampling time."""

    def __post_init__(self) -> None:
        for name in ("reltol", "abstol"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"IntegratorSettings.{name} must be positive and finite, got {v}")
        if self.max_num_steps < 1:
            raise ConfigError(
                f"IntegratorSettings.max_num_steps must be >= 1, got {self.max_num_steps}"
            )

    def cvodes_options(self) -> dict[str, Any]:
        """The options dictionary passed to ``casadi.integrator(..., "cvodes", ...)``."""
        return {
            "reltol": self.reltol,
            "abstol": self.abstol,
            "max_num_steps": self.max_num_steps,
        }


def _frozen(a: ArrayLike) -> NDArray[np.float64]:
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class Linearization:
    """The model linearized at a point ``(x, u, w)``.

    Continuous: ``dx/dt ≈ f(x, u, w) + A dx + B du + E dw``; one-step map:
    ``x' ≈ F(x, u, w) + Ad dx + Bd du + Ed dw``.

    The arrays are read-only. At a steady state ``F(x, u, w) = x`` and ``Ad = expm(A dt)``.

    Attributes:
        x: state of the point, shape ``(n_x,)``.
        u: input of the point, shape ``(n_u,)``.
        w: disturbance of the point, shape ``(n_w,)``.
        dt: sampling time of the discrete part (min).
        A: ``∂f/∂x`` (1/min), shape ``(n_x, n_x)``.
        B: ``∂f/∂u`` (state unit per input unit per min), shape ``(n_x, n_u)``.
        E: ``∂f/∂w`` (per min), shape ``(n_x, n_w)``.
        x_next: ``F(x, u, w)``, shape ``(n_x,)``.
        Ad: ``∂F/∂x`` (dimensionless), shape ``(n_x, n_x)``.
        Bd: ``∂F/∂u``, shape ``(n_x, n_u)``.
        Ed: ``∂F/∂w``, shape ``(n_x, n_w)``.
    """

    x: NDArray[np.float64] = field(repr=False)
    u: NDArray[np.float64] = field(repr=False)
    w: NDArray[np.float64] = field(repr=False)
    dt: float
    A: NDArray[np.float64] = field(repr=False)
    B: NDArray[np.float64] = field(repr=False)
    E: NDArray[np.float64] = field(repr=False)
    x_next: NDArray[np.float64] = field(repr=False)
    Ad: NDArray[np.float64] = field(repr=False)
    Bd: NDArray[np.float64] = field(repr=False)
    Ed: NDArray[np.float64] = field(repr=False)


class CasadiModel:
    """A plant model ``dx/dt = f(x, u, w)`` in CasADi, with its one-step map over ``dt``.

    Built once at construction; afterwards every call only evaluates prebuilt CasADi functions.

    Public CasADi functions (for other CasADi problems, e.g. an IPOPT steady-state or MPC problem):

    - ``rhs_function``: ``(x, u, w) -> xdot``, the right-hand side (SX, so it embeds cheaply).
    - ``step_function``: ``(x, u, w) -> x_next``, one step of ``dt`` by CVODES. CasADi can
      differentiate it, but its adjoint (reverse) sensitivities at these tolerances can fail from
      ignition corners (``CV_TOO_MUCH_WORK``); prefer ``step_jacobian_function`` for Jacobians.
    - ``step_jacobian_function``: ``(x, u, w) -> (Ad, Bd, Ed)``, Jacobians of the one-step map
      (from the variational equation, integrated alongside the state).
    - ``rhs_jacobian_function``: ``(x, u, w) -> (A, B, E)``, Jacobians of the right-hand side.

    Args:
        spec: names, units, boxes and sampling time of the plant.
        rhs: symbolic right-hand side ``(x, u, w) -> dx/dt`` (per min), called once on SX symbols.
        dt: step length of the one-step map (min); ``spec.dt`` if None.
        settings: integrator settings.

    Raises:
        SpecError: ``dt`` is not a positive finite time, or ``rhs`` returns the wrong shape.
    """

    def __init__(
        self,
        spec: PlantSpec,
        rhs: SymbolicRHS,
        dt: float | None = None,
        settings: IntegratorSettings | None = None,
    ) -> None:
        self.spec = spec
        self.dt = float(spec.dt if dt is None else dt)
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise SpecError(f"dt must be a positive finite time (min), got {dt}")
        self.settings = settings or IntegratorSettings()
        n_x, n_u, n_w = spec.n_x, spec.n_u, spec.n_w

        x = ca.SX.sym("x", n_x)
        u = ca.SX.sym("u", n_u)
        w = ca.SX.sym("w", n_w)
        xdot = ca.vertcat(rhs(x, u, w))
        if xdot.shape != (n_x, 1):
            raise SpecError(
                f"rhs must return shape ({n_x}, 1) for {spec.state_names}, got {xdot.shape}"
            )
        io_names = (["x", "u", "w"], ["xdot"])
        self.rhs_function = ca.Function("rhs", [x, u, w], [xdot], *io_names)
        self.rhs_jacobian_function = ca.Function(
            "rhs_jacobian",
            [x, u, w],
            [ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.jacobian(xdot, w)],
            ["x", "u", "w"],
            ["A", "B", "E"],
        )

        dae = {"x": x, "p": ca.vertcat(u, w), "ode": xdot}
        self._integrator = ca.integrator(
            "one_step", "cvodes", dae, 0.0, self.dt, self.settings.cvodes_options()
        )
        # The integrator is not SX-expandable, so the wrappers are built on MX symbols.
        xm = ca.MX.sym("x", n_x)
        um = ca.MX.sym("u", n_u)
        wm = ca.MX.sym("w", n_w)
        x_next = self._integrator(x0=xm, p=ca.vertcat(um, wm))["xf"]
        self.step_function = ca.Function(
            "step", [xm, um, wm], [x_next], ["x", "u", "w"], ["x_next"]
        )
        # Jacobians of the one-step map from the variational equation S' = A S + [0 | B E],
        # S(0) = [I | 0], integrated together with x by CVODES at the same tolerances: one
        # integrator call, where ca.jacobian of the MX call above costs ~3 sensitivity solves for
        # the same values to ~1e-11.
        n_z = n_x + n_u + n_w
        S = ca.SX.sym("S", n_x, n_z)
        Sdot = ca.jacobian(xdot, x) @ S + ca.horzcat(
            ca.SX.zeros(n_x, n_x), ca.jacobian(xdot, ca.vertcat(u, w))
        )
        variational = ca.integrator(
            "one_step_variational",
            "cvodes",
            {
                "x": ca.vertcat(x, ca.vec(S)),
                "p": ca.vertcat(u, w),
                "ode": ca.vertcat(xdot, ca.vec(Sdot)),
            },
            0.0,
            self.dt,
            self.settings.cvodes_options(),
        )
        S0 = ca.DM(np.hstack([np.eye(n_x), np.zeros((n_x, n_u + n_w))]))
        xS = variational(x0=ca.vertcat(xm, ca.vec(S0)), p=ca.vertcat(um, wm))["xf"]
        S_end = ca.reshape(xS[n_x:], n_x, n_z)
        self.step_jacobian_function = ca.Function(
            "step_jacobian",
            [xm, um, wm],
            [S_end[:, :n_x], S_end[:, n_x : n_x + n_u], S_end[:, n_x + n_u :]],
            ["x", "u", "w"],
            ["Ad", "Bd", "Ed"],
        )
        self._maps: dict[int, ca.Function] = {}
        self._rootfinders: dict[tuple[str, ...], ca.Function] = {}

    def __repr__(self) -> str:
        return f"CasadiModel(spec={self.spec.name!r}, dt={self.dt}, settings={self.settings})"

    def rhs(self, x: ArrayLike, u: ArrayLike, w: ArrayLike | None = None) -> NDArray[np.float64]:
        """Time derivative ``dx/dt`` (state units per min) at one point, shape ``(n_x,)``."""
        xa, ua, wa = self._check_point(x, u, w)
        return self.rhs_function(xa, ua, wa).full().ravel()

    def step(self, x: ArrayLike, u: ArrayLike, w: ArrayLike | None = None) -> NDArray[np.float64]:
        """The state after one step of ``dt`` under constant ``u`` and ``w``, shape ``(n_x,)``.

        Args:
            x: state, shape ``(n_x,)``.
            u: input, shape ``(n_u,)``, inside ``spec.U``.
            w: disturbance, shape ``(n_w,)``; zeros if None.

        Raises:
            SpecError: an argument has the wrong shape, is not finite, or ``u`` is outside ``U``.
            ModelError: the integrator failed.
        """
        xa, ua, wa = self._check_point(x, u, w)
        return self._call(self.step_function, (xa, ua, wa), xa, ua, wa)[0].ravel()

    def step_batch(
        self, X: ArrayLike, U: ArrayLike, W: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """One step of ``dt`` for ``n`` independent points, shape ``(n, n_x)``.

        Args:
            X: states, shape ``(n, n_x)``.
            U: inputs, shape ``(n, n_u)``, each inside ``spec.U``.
            W: disturbances, shape ``(n, n_w)``; zeros if None.

        Raises:
            SpecError: an argument has the wrong shape, is not finite, or a ``u`` is outside ``U``.
            ModelError: the integrator failed for some point.
        """
        Xa, Ua, Wa = self._check_batch(X, U, W)
        n = Xa.shape[0]
        if n == 0:
            return np.empty((0, self.spec.n_x))
        F = self._maps.get(n)
        if F is None:
            if len(self._maps) >= _MAX_CACHED_MAPS:
                self._maps.pop(next(iter(self._maps)))
            F = self._maps[n] = self.step_function.map(n)
        try:
            out = F(Xa.T, Ua.T, Wa.T).full().T
        except RuntimeError as e:
            raise ModelError(f"integrator failed in a batch of {n} points: {e}") from e
        bad = ~np.all(np.isfinite(out), axis=1)
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise ModelError(
                f"non-finite next state for row {i}: x = {Xa[i].tolist()}, u = {Ua[i].tolist()}, "
                f"w = {Wa[i].tolist()}"
            )
        return np.ascontiguousarray(out)

    def jacobians(
        self, x: ArrayLike, u: ArrayLike, w: ArrayLike | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Jacobians of the one-step map ``F(x, u, w)`` at one point.

        Returns:
            ``(Ad, Bd, Ed) = (∂F/∂x, ∂F/∂u, ∂F/∂w)`` of shapes ``(n_x, n_x)``, ``(n_x, n_u)``,
            ``(n_x, n_w)``.
        """
        xa, ua, wa = self._check_point(x, u, w)
        Ad, Bd, Ed = self._call(self.step_jacobian_function, (xa, ua, wa), xa, ua, wa)
        return Ad, Bd, Ed

    def linearize(
        self, x_s: ArrayLike, u_s: ArrayLike, w_s: ArrayLike | None = None
    ) -> Linearization:
        """Continuous and discrete linearization at ``(x_s, u_s, w_s)`` (usually a steady state).

        Example:
            >>> m = cstr_model()
            >>> x_s, u_s = m.steady_state({"T": 354.98})
            >>> lin = m.linearize(x_s, u_s)
            >>> bool(np.allclose(lin.x_next, x_s, atol=1e-9))
            True
        """
        xa, ua, wa = self._check_point(x_s, u_s, w_s)
        A, B, E = (m.full() for m in self.rhs_jacobian_function(xa, ua, wa))
        x_next = self.step(xa, ua, wa)
        Ad, Bd, Ed = self.jacobians(xa, ua, wa)
        return Linearization(
            x=_frozen(xa),
            u=_frozen(ua),
            w=_frozen(wa),
            dt=self.dt,
            A=_frozen(A),
            B=_frozen(B),
            E=_frozen(E),
            x_next=_frozen(x_next),
            Ad=_frozen(Ad),
            Bd=_frozen(Bd),
            Ed=_frozen(Ed),
        )

    def steady_state(
        self,
        fixed: Mapping[str, float],
        guess: Mapping[str, float] | None = None,
        w: ArrayLike | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """A steady state ``f(x, u, w) = 0`` with some states/inputs fixed, by Newton's method.

        Exactly ``n_u`` of the states and inputs must be fixed, so that ``n_x`` unknowns remain for
        the ``n_x`` equations. Where several steady states exist (the CSTR at fixed ``T_c``), the
        one found depends on ``guess``.

        Args:
            fixed: values of the fixed variables by name (``spec.state_names`` or
                ``spec.input_names``), e.g. ``{"T": 354.98}``, in the spec's units.
            guess: starting values of some unknowns by name; the rest start at the centre of their
                box (``X`` or ``U``).
            w: disturbance, shape ``(n_w,)``; zeros if None.

        Returns:
            ``(x_s, u_s)`` of shapes ``(n_x,)`` and ``(n_u,)``.

        Raises:
            SpecError: an unknown name (the message lists the valid ones), the wrong number of fixed
                variables, or a non-finite value.
            ModelError: Newton's method did not converge.

        Example:
            >>> x_s, u_s = cstr_model().steady_state({"T": 354.98})
            >>> x_s.round(4), u_s.round(2)
            (array([  0.4132, 354.98  ]), array([298.68]))
        """
        spec = self.spec
        names = spec.state_names + spec.input_names
        self._check_names(fixed, names, "fixed")
        self._check_names(guess or {}, names, "guess")
        if len(fixed) != spec.n_u:
            raise SpecError(
                f"steady_state needs exactly {spec.n_u} fixed variable(s) among {', '.join(names)} "
                f"(n_x = {spec.n_x} unknowns for n_x equations), got {sorted(fixed)}"
            )
        for name, v in {**fixed, **(guess or {})}.items():
            if not math.isfinite(float(v)):
                raise SpecError(f"steady_state: {name} = {v} is not finite")
        overlap = sorted(set(fixed) & set(guess or {}))
        if overlap:
            raise SpecError(f"steady_state: {overlap} are fixed and cannot also have a guess")
        wa = spec.check_disturbance(w)

        fixed_names = tuple(n for n in names if n in fixed)
        free_names = tuple(n for n in names if n not in fixed)
        centre = dict(zip(names, np.concatenate([spec.X.center, spec.U.center]), strict=True))
        z0 = np.array([float((guess or {}).get(n, centre[n])) for n in free_names])
        par = np.concatenate([[float(fixed[n]) for n in fixed_names], wa])

        solver = self._rootfinder(fixed_names)
        try:
            z = solver(z0, par).full().ravel()
        except RuntimeError as e:
            raise ModelError(
                f"steady state not found for fixed {dict(fixed)} from guess "
                f"{dict(zip(free_names, z0.tolist(), strict=True))}: {e}"
            ) from e
        values = {
            **{n: float(fixed[n]) for n in fixed_names},
            **dict(zip(free_names, z, strict=True)),
        }
        full = np.array([values[n] for n in names])
        x_s, u_s = full[: spec.n_x], full[spec.n_x :]
        residual = self.rhs_function(x_s, u_s, wa).full().ravel()
        if not (np.all(np.isfinite(full)) and np.max(np.abs(residual)) <= 1e-8):
            raise ModelError(
                f"steady state not found for fixed {dict(fixed)}: ended at "
                f"{values} with residual {residual.tolist()}"
            )
        return x_s, u_s

    def _rootfinder(self, fixed_names: tuple[str, ...]) -> ca.Function:
        solver = self._rootfinders.get(fixed_names)
        if solver is not None:
            return solver
        spec = self.spec
        names = spec.state_names + spec.input_names
        free_names = [n for n in names if n not in fixed_names]
        z = ca.SX.sym("z", len(free_names))
        par = ca.SX.sym("p", len(fixed_names) + spec.n_w)
        by_name = {n: z[i] for i, n in enumerate(free_names)}
        by_name.update({n: par[i] for i, n in enumerate(fixed_names)})
        full = ca.vertcat(*[by_name[n] for n in names])
        w = par[len(fixed_names) :]
        residual = self.rhs_function(full[: spec.n_x], full[spec.n_x :], w)
        g = ca.Function("steady_state_residual", [z, par], [residual])
        solver = ca.rootfinder(
            "steady_state", "newton", g, {"abstol": 1e-12, "max_iter": 100, "error_on_fail": True}
        )
        self._rootfinders[fixed_names] = solver
        return solver

    @staticmethod
    def _check_names(given: Mapping[str, float], valid: tuple[str, ...], what: str) -> None:
        unknown = [k for k in given if k not in valid]
        if unknown:
            raise SpecError(
                f"{what}: unknown variable {unknown[0]!r}; valid names: {', '.join(valid)}"
            )

    def _check_point(
        self, x: ArrayLike, u: ArrayLike, w: ArrayLike | None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        spec = self.spec
        return spec.check_state(x), spec.check_input(u), spec.check_disturbance(w)

    def _check_batch(
        self, X: ArrayLike, U: ArrayLike, W: ArrayLike | None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        spec = self.spec
        Xa = _batch(X, spec.n_x, spec.state_names, "states X", None)
        n = Xa.shape[0]
        Ua = _batch(U, spec.n_u, spec.input_names, "inputs U", n, spec.U.lo, spec.U.hi)
        if W is None:
            Wa = np.zeros((n, spec.n_w))
        else:
            Wa = _batch(W, spec.n_w, spec.disturbance_names, "disturbances W", n)
        return Xa, Ua, Wa

    def _call(
        self,
        f: ca.Function,
        args: tuple[NDArray[np.float64], ...],
        x: NDArray[np.float64],
        u: NDArray[np.float64],
        w: NDArray[np.float64],
    ) -> list[NDArray[np.float64]]:
        try:
            res = f(*args)
        except RuntimeError as e:
            raise ModelError(
                f"{f.name()} failed for x = {x.tolist()}, u = {u.tolist()}, w = {w.tolist()}: {e}"
            ) from e
        outs = [r.full() for r in (res if isinstance(res, (tuple, list)) else [res])]
        if not all(np.all(np.isfinite(o)) for o in outs):
            raise ModelError(
                f"{f.name()} returned non-finite values for x = {x.tolist()}, u = {u.tolist()}, "
                f"w = {w.tolist()}"
            )
        return outs


def _batch(
    a: ArrayLike,
    n_cols: int,
    names: tuple[str, ...],
    what: str,
    n_rows: int | None,
    lo: NDArray[np.float64] | None = None,
    hi: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != n_cols or (n_rows is not None and arr.shape[0] != n_rows):
        rows = "n" if n_rows is None else str(n_rows)
        raise SpecError(f"{what} must have shape ({rows}, {n_cols}) for {names}, got {arr.shape}")
    bad = ~np.isfinite(arr)
    if np.any(bad):
        i, j = np.argwhere(bad)[0]
        raise SpecError(f"{what}: {names[j]} = {arr[i, j]} in row {i} is not finite")
    if lo is not None and hi is not None:
        out = (arr < lo) | (arr > hi)
        if np.any(out):
            i, j = np.argwhere(out)[0]
            raise SpecError(
                f"{what}: {names[j]} = {arr[i, j]} in row {i} is outside its range "
                f"[{lo[j]}, {hi[j]}]"
            )
    return np.ascontiguousarray(arr)


def cstr_rhs_symbolic(x: Any, u: Any, w: Any, p: CSTRParameters | None = None) -> Any:
    """The CSTR right-hand side (paper Sec. 5.1) on CasADi symbols; same equations as ``cstr_rhs``.

    Args:
        x: ``[c_A (mol/L), T (K)]``, a CasADi SX/MX of shape ``(2, 1)``.
        u: ``[T_c (K)]``, shape ``(1, 1)``.
        w: ``[w_cAf (mol/L), w_Tf (K)]``, shape ``(2, 1)``.
        p: physical parameters; the paper's if None.

    Returns:
        ``dx/dt`` (mol/(L min), K/min), shape ``(2, 1)``.
    """
    p = p or CSTRParameters()
    cA, T, Tc = x[0], x[1], u[0]
    rate = p.k0 * ca.exp(-p.E_R / T) * cA  # reaction rate (mol/(L min))
    d_cA = p.q / p.V * (p.cAf + w[0] - cA) - rate
    d_T = (
        p.q / p.V * (p.Tf + w[1] - T)
        + p.minus_dH / (p.rho * p.cp) * rate
        + p.UA / (p.V * p.rho * p.cp) * (Tc - T)
    )
    return ca.vertcat(d_cA, d_T)


def cstr_model(
    params: CSTRParameters = CSTRParameters(),  # noqa: B008 - frozen, hence safe as a default
    dt: float = CSTR_SPEC.dt,
    **tolerances: Any,
) -> CasadiModel:
    """The paper's CSTR as a :class:`CasadiModel` on :data:`~plantsim.cstr.CSTR_SPEC`.

    Args:
        params: physical parameters (paper Table 1 by default).
        dt: sampling time (min).
        **tolerances: fields of :class:`IntegratorSettings` (``reltol``, ``abstol``,
            ``max_num_steps``); an unknown name raises ``ConfigError`` listing the valid ones.

    Example:
        >>> m = cstr_model()
        >>> m.step([0.5, 350.0], [300.0]).round(4)
        array([  0.5   , 349.9992])
    """
    settings = from_dict(IntegratorSettings, dict(tolerances))
    return CasadiModel(
        CSTR_SPEC, lambda x, u, w: cstr_rhs_symbolic(x, u, w, params), dt=dt, settings=settings
    )
