"""The sound worst-case check (beyond the paper): :class:`SoundCheck` and its affine enclosure.

The linearization behind the closed form and the MILP is not exact, so they can accept an input
whose true worst case leaves ``R`` (``tests/controllers/safety/test_worst_case.py`` rebuilds such
cases near the boundary). The sound check bounds the linearization remainder with the set
computation's own machinery (:mod:`plantsim.invariance`: Picard a-priori enclosures, Metzler
growth bound, Dormand–Prince centre with its error pad) and subtracts it from the margin; see
:class:`SoundCheck` for the guarantee and its one non-rigorous ingredient. It runs as the
hand-written C code for the paper's CSTR (:mod:`controllers._robust_fast`), as C generated from a
plant definition's expression graph for any other (:mod:`controllers.sound_codegen`), or as the
numpy reference :func:`affine_enclosure` for any :class:`~controllers.safety.sensitivity.
SensitivityModel`.

Registered as ``"sound"``: the plant's sensitivity model
(:func:`controllers.plant_models.sensitivity_model`), for a plant other than the CSTR with boxes
widened per failing dimension (``widen="failed"``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.plant_models import cstr_parameters, is_cstr, sensitivity_model
from controllers.safety._cstr_native import _c_model, _robust_fast
from controllers.safety.base import Verdict, _check_inputs, _check_tolerance, _rows, _ScaledFacets
from controllers.safety.closed_form import _AffineWorstCase
from controllers.safety.linearizers import AffinePrediction
from controllers.safety.registry import register_check
from controllers.safety.sensitivity import CSTRSensitivityModel, SensitivityModel
from plantsim import native
from plantsim.invariance import (
    DP_A,
    DP_B,
    DP_E,
    WIDEN0,
    CISConfig,
    growth_bound,
    matvec,
)
from plantsim.sets import Polytope
from plantsim.spec import Box, PlantSpec, SpecError

if TYPE_CHECKING:
    from plantsim.plant_config import ResolvedPlant

__all__ = ["WIDENINGS", "AffineEnclosure", "SoundCheck", "affine_enclosure"]


@dataclass(frozen=True)
class AffineEnclosure:
    """``f(x, u, w) ∈ x_c + S_c w ± rho`` for all ``w ∈ W``, per row.

    Attributes:
        x_c: DP5 centre ``≈ f(x, u, 0)``, shape ``(n, n_x)``.
        S_c: DP5 sensitivity ``≈ ∂f/∂w`` at ``(x, u, 0)``, shape ``(n, n_x, n_w)``.
        rho: remainder bound (state units), shape ``(n, n_x)``; ``inf`` where rejected.
        valid: the enclosure was accepted, shape ``(n,)``.
    """

    x_c: NDArray[np.float64]
    S_c: NDArray[np.float64]
    rho: NDArray[np.float64]
    valid: NDArray[np.bool_]


WIDENINGS = ("all", "failed")
"""How the a-priori box of a substep grows when its Picard test fails (:func:`affine_enclosure`)."""


def affine_enclosure(
    model: SensitivityModel,
    x: NDArray[np.float64],
    u: NDArray[np.float64],
    config: CISConfig,
    w_box: Box | None = None,
    widen: str = "all",
) -> AffineEnclosure:
    """A sound affine-in-``w`` enclosure of the one-step map from points (see :class:`SoundCheck`).

    Args:
        model: the plant model.
        x: states ``(n, n_x)`` (validated by the caller).
        u: inputs ``(n, n_u)``.
        config: substeps, pads, region margin, Picard tries, Jacobian inflation (the set
            computation's :class:`~plantsim.invariance.CISConfig`; its grid fields are unused).
        w_box: the disturbance box (``model.spec.W`` if None); must contain 0.
        widen: when a row's Picard test fails, ``"all"`` widens every dimension of its box (the
            set computation's rule, and the C code's) and ``"failed"`` only the dimensions whose
            test failed. Both are sound (any box that passes the test encloses the
            trajectories); ``"failed"`` converges where a disturbance reaches a state only
            through the coupling (Van de Vusse's ``c_B``): widening every dimension each try
            lets the disturbed state's box grow as fast as the coupled state's, which then stays
            a step behind through its own Jacobian term, and the pair is rejected.

    Raises:
        SpecError: ``w_box`` does not contain ``w = 0``, or ``widen`` is not valid.
    """
    if widen not in WIDENINGS:
        raise SpecError(f"widen must be one of {', '.join(WIDENINGS)}, got {widen!r}")
    spec = model.spec
    W = spec.W if w_box is None else w_box
    if not np.all((W.lo <= 0.0) & (W.hi >= 0.0)):
        raise SpecError(f"the disturbance box must contain w = 0 (the expansion point), got {W}")
    n, n_x = x.shape
    n_w = spec.n_w
    h = spec.dt / config.substeps
    scale = spec.X.width
    reg_lo = spec.X.lo - config.region_margin * scale
    reg_hi = spec.X.hi + config.region_margin * scale
    pad = config.pad_abs * scale
    infl = config.jacobian_inflation
    w_c, w_r = W.center, W.width / 2.0
    w_abs = np.maximum(np.abs(W.lo), np.abs(W.hi))
    W_lo = np.broadcast_to(W.lo, (n, n_w))
    W_hi = np.broadcast_to(W.hi, (n, n_w))
    zero_w = np.zeros((n, n_w))
    W_c = np.broadcast_to(w_c, (n, n_w))
    idx = np.arange(n_x)

    def bounds(lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        J = model.jacobian_bounds(lo, hi, u, u, W_lo, W_hi)
        jlo = J.jx_lo - infl * np.abs(J.jx_lo)
        jhi = J.jx_hi + infl * np.abs(J.jx_hi)
        return jlo, jhi, np.maximum(np.abs(jlo), np.abs(jhi)), J.jw_abs * (1.0 + infl)

    def aug_rhs(xs: NDArray, Ss: NDArray) -> tuple[NDArray, NDArray]:
        J_x, J_w = model.point_jacobians(xs, u, zero_w)
        return model.rhs(xs, u, zero_w), J_x @ Ss + J_w

    xc = x.copy()
    Sc = np.zeros((n, n_x, n_w))
    rho = np.zeros((n, n_x))
    ok = np.ones(n, dtype=bool)
    with np.errstate(all="ignore"):
        kx, kS = aug_rhs(xc, Sc)
        for _ in range(config.substeps):
            # (1) every state at t_k: |x(t_k; w) - x_c| <= |S_c| |w|max + rho
            s_k = np.abs(Sc) @ w_abs
            e_lo, e_hi = xc - s_k - rho, xc + s_k + rho
            # (2) a-priori box over the substep (the Picard test of invariance._substep)
            step = h * kx
            b_lo = np.minimum(e_lo, e_lo + step)
            b_hi = np.maximum(e_hi, e_hi + step)
            wid = b_hi - b_lo + 1e-6 * scale
            b_lo, b_hi = b_lo - WIDEN0 * wid, b_hi + WIDEN0 * wid
            accepted = np.zeros(n, dtype=bool)
            for _try in range(config.enclosure_tries):
                jlo, jhi, jabs, jw = bounds(b_lo, b_hi)
                rb = 0.5 * (b_hi - b_lo)
                fc = model.rhs(0.5 * (b_lo + b_hi), u, W_c)
                spread = matvec(jabs, rb) + jw @ w_r
                p_lo = e_lo + h * np.minimum(fc - spread, 0.0)
                p_hi = e_hi + h * np.maximum(fc + spread, 0.0)
                inside = (p_lo >= b_lo) & (p_hi <= b_hi)
                accepted |= np.all(inside, axis=1)
                if accepted.all():
                    break  # the bounds above are those of the final boxes
                nlo, nhi = np.minimum(b_lo, p_lo), np.maximum(b_hi, p_hi)
                wid = nhi - nlo
                keep = accepted[:, None] if widen == "all" else accepted[:, None] | inside
                b_lo = np.where(keep, b_lo, nlo - 0.5 * wid)
                b_hi = np.where(keep, b_hi, nhi + 0.5 * wid)
            else:
                jlo, jhi, jabs, jw = bounds(b_lo, b_hi)
            ok &= accepted & np.all((b_lo >= reg_lo) & (b_hi <= reg_hi), axis=1)
            # (3) bounds over the a-priori box x W: Metzler L, and the variation of J_x
            L = jabs.copy()
            L[:, idx, idx] = jhi[:, idx, idx]
            dJw = model.disturbance_jacobian_spread(b_lo, b_hi, u, W_lo, W_hi)
            Hx, Hw = model.jacobian_variation(b_lo, b_hi, u, W_lo, W_hi)
            # (4) sup over the substep of |Σ(s) w| and of |e(s)| (both obey
            #     |·|' <= |J_x| |·| + |J_w| |w|max from |S_c| |w|max)
            sigma, big1 = growth_bound(jabs, jw @ w_abs, s_k, h, scale)
            # (5) |J̄_x - J_0| <= min(J_hi - J_lo, (Hx |e| + Hw |w|max) / 2), and the remainder
            #     ρ' <= L ρ + |J̄_x - J_0| σ + ΔJ_w |w|max
            var = 0.5 * (Hx @ sigma[:, None, :, None] + Hw @ w_abs[None, None, :, None])[..., 0]
            dJ = np.fmin(jhi - jlo, var)  # fmin: a NaN (inf * 0) falls back to the width
            d = matvec(dJ, sigma) + dJw @ w_abs
            rho_new, big2 = growth_bound(L, d, rho, h, scale)
            # (6) centre and sensitivity: one Dormand-Prince 5(4) step of the augmented system
            ks_x, ks_S = [kx], [kS]
            for i in range(1, 6):
                xi = xc + h * sum(a * k for a, k in zip(DP_A[i], ks_x, strict=False))
                Si = Sc + h * sum(a * k for a, k in zip(DP_A[i], ks_S, strict=False))
                fx, fS = aug_rhs(xi, Si)
                ks_x.append(fx)
                ks_S.append(fS)
            xc = xc + h * sum(bb * k for bb, k in zip(DP_B, ks_x, strict=True))
            Sc = Sc + h * sum(bb * k for bb, k in zip(DP_B, ks_S, strict=True))
            kx, kS = aug_rhs(xc, Sc)
            ks_x.append(kx)
            ks_S.append(kS)
            err_x = h * sum(e * k for e, k in zip(DP_E, ks_x, strict=True) if e != 0.0)
            err_S = h * sum(e * k for e, k in zip(DP_E, ks_S, strict=True) if e != 0.0)
            rho = rho_new + config.pad_factor * (np.abs(err_x) + np.abs(err_S) @ w_abs) + pad
            ok &= ~big1 & ~big2
            ok &= np.all(np.isfinite(rho) & np.isfinite(xc), axis=1)
            ok &= np.all(np.isfinite(Sc), axis=(1, 2))
    rho = np.where(ok[:, None], rho, np.inf)
    return AffineEnclosure(xc, Sc, rho, ok)


def _c_applies(model: Any, spec: PlantSpec, widen: str) -> bool:
    """Whether the sound check's C code is this check's (built or not): the paper's CSTR model,
    the CSTR's shapes and the C code's widening."""
    shapes = (spec.n_x, spec.n_u, spec.n_w) == (2, 1, 2)
    return type(model) is CSTRSensitivityModel and shapes and widen == "all"


class SoundCheck:
    """A worst-case check that is sound for the exact one-step map (under one stated assumption).

    For each row it computes an **affine enclosure** of the one-step map in ``w``:

        |f(x, u, w) - (x_c + S_c w)| <= ρ   for every w ∈ W (elementwise, state units),

    with ``x_c``, ``S_c`` the Dormand–Prince 5(4) solution of the state and its variational
    equation ``Σ' = J_x Σ + J_w`` from ``(x, 0)`` at ``w = 0`` over ``config.substeps`` substeps,
    and ``ρ`` propagated per substep ``[t_k, t_k + h]`` by the set computation's own machinery
    (:mod:`plantsim.invariance`):

    1. ``E_k = x_c ± (|S_c| |w|max + ρ)`` contains every ``x(t_k; w)``; a Picard-tested a-priori
       box ``B_k`` (``E_k + [0, h] F(B_k, u, W) ⊆ B_k``) contains every trajectory over the
       substep — the true ones, the centre (``w = 0``) and those of the affine family
       ``x_c + S_c w`` with disturbance ``w``;
    2. the remainder ``δ(s) = x(s; w) - x_0(s) - Σ(s) w`` of the affine family (``x_0`` the
       centre trajectory, ``Σ`` its sensitivity from ``Σ(0) = S_c``) obeys
       ``δ' = J̄ δ + (J̄ - J_0) Σ w + (J̄_w - J_w0) w`` with mean-value Jacobians ``J̄`` (along
       the segment from ``x_0`` to the family trajectory, inside ``B_k × W``) and
       ``J_0 = J_x(x_0)``. Bounds over ``B_k × W``: the interval Jacobian ``[J_lo, J_hi]``, its
       Metzler bound ``L``, ``σ ≥ |Σ(s) w|`` and ``≥ |x_fam(s) - x_0(s)|`` (both obey
       ``|·|' <= |J_x| |·| + |J_w| |w|max``; a growth bound from ``|S_c| |w|max``), and
       ``|J̄ - J_0| <= min(J_hi - J_lo, (H_x σ + H_w |w|max) / 2)`` with ``H`` the model's
       bounds of the second derivatives (:meth:`SensitivityModel.jacobian_variation`) — the
       second form makes the remainder second order in ``w``, as it truly is. By the comparison
       lemma ``ρ_{k+1} = exp(L h) ρ_k + ∫_0^h exp(L s) ds (|J̄ - J_0| σ + ΔJ_w |w|max)``,
       bounded by :func:`~plantsim.invariance.growth_bound` (Taylor series with its remainder); the
       first term carries the earlier error, for the true trajectories, through the flow;
    3. plus ``pad_factor`` times the DP5(4) error estimate of ``x_c`` and of ``S_c |w|max``, plus
       ``pad_abs`` of the width of ``X`` — the local errors of the centre and sensitivity steps.

    The margin is then ``min_i (b̂_i - Â_i x_c - |Â_i S_c| w̄ - |Â_i| ρ)`` (scaled facets
    ``Â``, symmetric ``W``; general boxes use ``w_c`` and the half-width), and ``x_pred``,
    ``w_worst`` are ``x_c + S_c w`` at the vertex of the worst facet. A row whose Picard test
    fails (``enclosure_tries`` widenings) or whose a-priori box leaves ``X`` widened by
    ``region_margin`` is rejected: ``margin = -inf``, ``safe = False``, and ``x_pred`` is NaN
    where the centre itself left that widened box (a runaway such as ignition).

    Guarantee: if the check says safe, then ``f(x, u, w) ∈ R`` with scaled margin at least
    ``tolerance`` for **every** ``w ∈ W`` — for the exact solution of the model's ODE, under
    the assumption of :mod:`plantsim.invariance`, its one non-rigorous ingredient: that
    ``pad_factor`` (10) times the DP5(4) error estimate bounds the local error of the 5th-order
    step (here of the augmented state + sensitivity system). It also takes the model's bounds
    as given (interval Jacobians, second derivatives, the spread of ``∂F/∂w``: closed forms for
    the CSTR, the second derivatives checked against finite differences in the tests); no
    directed rounding (Jacobian bounds inflated by ``jacobian_inflation``). The default
    ``tolerance`` 1e-5 covers the plant FMU's own integration error — tested within 1e-6 of
    each state's range against Radau at rtol 1e-12, i.e. within
    ``‖A_i D‖_1 / ‖A_i D‖_2 · 1e-6 <= 1.5e-6`` in scaled margin — so the plant's next state
    lies in ``R`` too.

    Tightness and cost, measured on random ``(x, u)`` with ``x`` in the RCIS (default settings,
    6 substeps; 3,000 cases): the sound margin lay below the true worst case (FMU on a
    21 x 21 grid over ``W``) by 4.5e-5 to 9.0e-4, median 1.2e-4 (scaled), while the linearized
    margin erred by up to 6.0e-4 on the optimistic side; more substeps tighten the margin at a
    proportional cost. For the paper's CSTR (:class:`CSTRSensitivityModel`) the check runs in C
    (``backend="auto"``/``"c"``: :mod:`controllers._robust_fast`, the same operations in the same
    order, tested equal row by row); the numpy reference (``backend="numpy"``, any
    :class:`SensitivityModel`) is dominated by numpy's overhead on tiny arrays for one row
    (``benchmarks/bench_robust.py`` times both). The C code
    takes the Taylor remainder of the growth bound at each row's own norm, the numpy code at the
    batch's largest — for one row the same, otherwise never larger and still a bound, so the
    guarantee above holds for both.

    Args:
        region: the safe set ``R`` (the RCIS polytope).
        model: the plant model; the paper's CSTR (:class:`CSTRSensitivityModel`) if None.
        tolerance: required scaled margin (default 1e-5).
        config: the enclosure settings (``substeps``, ``pad_factor``, ``pad_abs``,
            ``region_margin``, ``enclosure_tries``, ``jacobian_inflation``); the set
            computation's defaults (:class:`~plantsim.invariance.CISConfig`) if None.
        backend: ``"auto"`` (C for the paper's CSTR when the extension is built; for a plant
            definition's ``DerivedSensitivityModel`` the C code generated and compiled at run
            time by :mod:`controllers.sound_codegen` when a compiler works; else numpy, saying
            why once), ``"c"``, ``"generated"`` (errors if they do not apply) or ``"numpy"``.
        widen: how a failing Picard test grows the a-priori box (:func:`affine_enclosure`):
            ``"all"`` (the default, the C code's) or ``"failed"`` (numpy only; for plants whose
            disturbance reaches some states only through the coupling, e.g. Van de Vusse).

    Raises:
        SpecError: a model without the needed methods, ``W`` without ``0``, a bad ``config``
            or ``backend``.
    """

    def __init__(
        self,
        region: Polytope,
        model: SensitivityModel | None = None,
        tolerance: float = 1e-5,
        config: CISConfig | None = None,
        backend: str = "auto",
        widen: str = "all",
    ) -> None:
        model = model if model is not None else CSTRSensitivityModel()
        for name in (
            "rhs",
            "jacobian_bounds",
            "point_jacobians",
            "disturbance_jacobian_spread",
            "jacobian_variation",
        ):
            if not callable(getattr(model, name, None)):
                raise SpecError(
                    f"SoundCheck needs a SensitivityModel with {name}(); got {type(model).__name__}"
                )
        self.model = model
        self.spec = model.spec
        W = self.spec.W
        if not np.all((W.lo <= 0.0) & (W.hi >= 0.0)):
            raise SpecError(f"the disturbance box must contain w = 0, got {W}")
        self.region = region
        self.tolerance = _check_tolerance(tolerance)
        self.config = config if config is not None else CISConfig()
        if not isinstance(self.config, CISConfig):
            raise SpecError(f"config must be a CISConfig, got {type(self.config).__name__}")
        self._facets = _ScaledFacets(region, self.spec)
        self._solve = _AffineWorstCase(self._facets, W)
        self._abs_A = np.abs(self._facets.A)
        if widen not in WIDENINGS:
            raise SpecError(f"widen must be one of {', '.join(WIDENINGS)}, got {widen!r}")
        self.widen = widen
        c_ok = _robust_fast is not None and _c_applies(model, self.spec, widen)
        if backend not in ("auto", "c", "generated", "numpy"):
            raise SpecError(f"backend must be 'auto', 'c', 'generated' or 'numpy', got {backend!r}")
        if backend == "c" and not c_ok:
            raise SpecError(
                "backend 'c' needs the built extension controllers._robust_fast, the CSTR "
                f"model (CSTRSensitivityModel) and widen='all', got {type(model).__name__}, "
                f"widen={widen!r}"
                + ("" if _robust_fast is not None else "; the extension is not built")
            )
        self.backend = "c" if (backend == "c" or (backend == "auto" and c_ok)) else "numpy"
        if backend == "auto" and _robust_fast is None and _c_applies(model, self.spec, widen):
            native.note_fallback("controllers._robust_fast")  # C would have applied: numpy
        self._c = (
            _c_model(model.params, self.spec, self.config, self._facets.A, self._facets.b)
            if self.backend == "c"
            else None
        )
        self._gen = None  # the generated C code (controllers.sound_codegen) for other models
        if backend == "generated" or (backend == "auto" and self.backend == "numpy"):
            from controllers import sound_codegen as sg

            if backend == "generated" and not sg.applies(model):
                raise SpecError(
                    "backend 'generated' needs a plant definition's DerivedSensitivityModel "
                    f"(PlantDefinition.sensitivity_model()), got {type(model).__name__}"
                )
            if sg.applies(model):
                try:
                    gen = sg.compiled(model)  # type: ignore[arg-type]
                except sg.GeneratedCodeError as e:
                    if backend == "generated":
                        raise
                    sg.note_fallback(str(e))
                else:
                    self._gen = sg.SoundKernel(gen, self.config, self._facets.A,
                                               self._facets.b, widen)  # fmt: skip
                    self.backend = "generated"

    def enclosure(self, x: ArrayLike, u: ArrayLike) -> AffineEnclosure:
        """The affine enclosure of every row (see the class docstring)."""
        xa, ua = _check_inputs(self.spec, x, u)
        if self._gen is not None:
            return AffineEnclosure(*self._gen.enclosure(xa, ua))
        if self._c is None:
            return affine_enclosure(self.model, xa, ua, self.config, widen=self.widen)
        xa, ua = np.ascontiguousarray(xa), np.ascontiguousarray(ua)
        n = len(xa)
        x_c, S_c, rho = np.empty((n, 2)), np.empty((n, 2, 2)), np.empty((n, 2))
        valid = np.empty(n, dtype=np.uint8)
        _robust_fast.enclosure(self._c, n, xa, ua, x_c, S_c, rho, valid)
        return AffineEnclosure(x_c, S_c, rho, valid.astype(bool))

    def check(self, x: ArrayLike, u: ArrayLike) -> Verdict:
        if self._c is not None:
            xa, ua = _rows(self.spec, x, u)
            xa, ua = np.ascontiguousarray(xa), np.ascontiguousarray(ua)
            n = len(xa)
            margin, x_pred, w = np.empty(n), np.empty((n, 2)), np.empty((n, 2))
            valid = np.empty(n, dtype=np.uint8)
            _robust_fast.sound(self._c, n, xa, ua, margin, x_pred, w, valid)
            return Verdict(margin >= self.tolerance, x_pred, margin, w)
        if self._gen is not None:
            margin, x_pred, w, _ = self._gen.check(*_rows(self.spec, x, u))
            return Verdict(margin >= self.tolerance, x_pred, margin, w)
        enc = self.enclosure(x, u)
        pred = AffinePrediction(enc.x_c, enc.S_c)
        with np.errstate(invalid="ignore"):
            extra = np.where(enc.valid[:, None], enc.rho @ self._abs_A.T, 0.0)
            J, w, _ = self._solve(pred, extra)
        margin = np.where(enc.valid, -J, -np.inf)
        with np.errstate(invalid="ignore", over="ignore"):  # a runaway's centre: NaN-ed below
            x_pred = pred.at(w)
        lo = self.spec.X.lo - self.config.region_margin * self.spec.X.width
        hi = self.spec.X.hi + self.config.region_margin * self.spec.X.width
        with np.errstate(invalid="ignore"):
            wild = ~enc.valid & ~np.all((x_pred >= lo) & (x_pred <= hi), axis=1)
        x_pred[wild] = np.nan  # the centre itself ran away (e.g. ignition): no prediction
        return Verdict(margin >= self.tolerance, x_pred, margin, w)

    def describe(self) -> dict[str, Any]:
        c = self.config
        return {
            "kind": "worst_case_sound",
            "backend": self.backend,
            **({"generated": self._gen.describe()} if self._gen is not None else {}),
            "widen": self.widen,
            "tolerance": self.tolerance,
            "model": self.model.to_dict(),
            "enclosure": {
                "substeps": c.substeps,
                "pad_factor": c.pad_factor,
                "pad_abs": c.pad_abs,
                "region_margin": c.region_margin,
                "enclosure_tries": c.enclosure_tries,
                "jacobian_inflation": c.jacobian_inflation,
            },
            "W": self.spec.W.to_dict(),
            "region": self.region.to_dict(),
        }


def _sound(plant: ResolvedPlant, region: Polytope) -> SoundCheck:
    """The sound check on ``plant``'s sensitivity model: C for the CSTR (with its parameters),
    the definition's derived bounds otherwise."""
    if is_cstr(plant) and cstr_parameters(plant) is None:
        return SoundCheck(region)
    if is_cstr(plant):
        return SoundCheck(region, sensitivity_model(plant))  # C, the plant's params
    # the derived bounds; "failed" widening: see affine_enclosure
    return SoundCheck(region, sensitivity_model(plant), widen="failed")


register_check("sound", _sound)
