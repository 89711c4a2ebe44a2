"""Control invariant sets (CIS) and robust CIS (RCIS) by the graph algorithm, with a certificate.

This package computes, for a plant ``dx/dt = F(x, u, w)`` sampled with a zero-order hold over
``dt`` (the one-step map ``x' = f(x, u, w)`` of paper eq. (1)), a *sound* inner approximation of
the maximal (robust) control invariant set inside the state box ``X`` (paper Defs. 1 and 2), an
outer approximation of it, a convex polytope ``R = {x : A x <= b}`` (paper eq. (polytope)) that is
itself certified control invariant, and a backup table of certified safe inputs for every part
of ``R``. It follows the graph-based algorithm of Decardi-Nelson & Liu (Comput. Chem. Eng. 145
(2021) 107177), which the paper uses (Sec. 5.1, Sec. 6).

Pipeline:

1. **Grid.** ``X`` is cut into ``n_cells`` closed boxes (cells); each input coordinate of ``U`` is
   discretised into ``n_inputs`` values (grid points including both bounds).
2. **Successor enclosure** (:func:`successor_enclosures`). For every (cell, input) pair a box that
   contains ``f(x, u, w)`` for *all* ``x`` in the cell and all ``w`` in ``W`` (robust case) or
   ``w = 0`` (nominal case). It is the centre trajectory ``z(t)`` (cell centre, ``w`` at the centre
   of ``W``) plus a radius ``r(t)`` from a componentwise growth bound, over ``substeps`` equal
   substeps of length ``h = dt / substeps``:

   * *A-priori enclosure.* For the current box ``E = [z - r, z + r]`` a box ``B`` is accepted only
     if the Picard test ``E + [0, h] F(B) ⊆ B`` holds, with ``F(B)`` enclosed by the mean-value form
     ``F(c_B, u, w_c) ± (|J_x|(B) r_B + |J_u|(B) r_u + |J_w|(B) r_w)``. Then every trajectory that
     starts in ``E`` stays in ``B`` over the substep (Picard–Lindelöf). A pair whose test fails
     after ``enclosure_tries`` widenings, or whose tube leaves the bounded region (``X`` widened
     by ``region_margin`` of its width on each side), is **rejected** (treated as unsafe). This is
     what makes the stiff ignition of the CSTR harmless: such pairs are discarded, never integrated
     with a diverging scheme.
   * *Growth bound.* With ``L`` the Metzler bound of ``J_x`` over ``B`` (``L_ii = sup J_ii``,
     ``L_ij = sup |J_ij|``) and ``d = |J_u|(B) r_u + |J_w|(B) r_w``, the deviation of any trajectory
     from the true trajectory through the centre satisfies ``|e(t)| <= ρ(t)`` with
     ``ρ' = L ρ + d`` (comparison lemma; valid because ``B`` is convex and contains both). The new
     radius is ``exp(L h) r + ∫_0^h exp(L s) ds d``, computed as the exponential of the augmented
     Metzler matrix ``[[L, d], [0, 0]] h`` by a Taylor series (with its truncation remainder added
     elementwise; scaling and squaring where the norm exceeds 1) in coordinates scaled by the
     width of ``X``. ``sup`` over ``B`` comes from the model's interval Jacobian (exact ranges
     for the CSTR), so the bound holds for every point of the cell, not just sampled corners.
   * *Centre trajectory.* ``z`` is advanced by one Dormand–Prince 5(4) step per substep. Its local
     error is **estimated** by the embedded 4th-order pair and added to the radius, inflated by
     ``pad_factor`` (default 10), plus ``pad_abs`` times the width of ``X`` per substep. This is the
     one non-rigorous ingredient: we *assume* ``pad_factor`` times the DP5(4) estimate bounds the
     local error of the 5th-order solution (in the asymptotic regime the estimate is of the
     4th-order solution, which is far less accurate). For the CSTR with ``h = dt / 6`` the
     estimates along steps that end in ``X`` are ~1e-9 K (median) and at most ~2e-6 K per
     substep, four orders below the cell half-width of 0.025 K. The tests check whole
     enclosures against an independent Radau reference on random points (cell corners included),
     inputs and disturbances (vertices of ``W`` included).
   * *Round-off.* No directed rounding. Jacobian bounds are inflated by the relative factor
     ``jacobian_inflation`` (1e-9) and the Taylor remainder bound is added; float64 round-off in the
     centre is orders of magnitude below ``pad_abs``.

   Guarantee (under the DP5 pad assumption and exact Jacobian bounds from the model): for every
   ``x`` in the cell and every ``w`` in ``W``, the exact ``f(x, u, w)`` lies in the successor box.
3. **Fixed point** (:func:`inner_fixed_point`). Start with all cells; repeatedly remove every cell
   that has no input whose successor box lies in ``X`` and meets no removed cell (the count of
   removed cells in the box's index rectangle is read from an n-D prefix sum). The greatest fixed
   point ``C`` is a (robust) CIS: every ``x`` in ``∪C`` has a grid input that keeps ``f(x, u, w)``
   in ``∪C`` for all ``w`` — an *inner* approximation of the maximal (R)CIS.
4. **Outer approximation** (:func:`outer_fixed_point`). Successor boxes over cell × input
   *interval* (the input grid's spacing) for fixed disturbances (``w = 0``; the vertices of ``W`` in
   the robust case, since a RCIS is control invariant under every constant ``w``); a cell is
   removed when, for some such ``w``, no input interval's box meets a remaining cell. Every point
   of the maximal (R)CIS — with the continuous ``U`` — stays in the outer cell set. Pairs whose
   enclosure was rejected count as "may meet" (conservative for the outer set); the outer pass
   tracks tubes in a much larger region (``outer_region_margin``) and retries rejected pairs with
   ``refine`` times more substeps, yet the runaway (ignition) corner at high ``c_A`` and ``T``
   stays unresolved, so the outer set is loose there.
5. **Certified polytope** (:func:`fit_polytope`, :func:`certify`). A polytope with fixed facet
   directions is started at the support of the inner cells and cut (greedy weighted set cover:
   the facet shift excluding the most failing cells per unit of lost area first) until
   :func:`certify` holds, then facets are pushed back out by bisection while it still holds. The
   certificate: every cell that meets ``R`` has a
   grid input whose successor box lies inside ``R``. Then ``R`` is (robust) control invariant by
   itself, whatever the cells are. ``R ⊆ X`` holds because the facets of ``X`` are kept. With
   ``FitConfig.adaptive`` the number of directions is doubled until ``R`` keeps
   ``min_retention`` of the cells' area (or ``max_directions`` is reached, which is reported).
6. **Backup table** (:class:`BackupTable`): per cell that meets ``R``, the certified inputs and the
   one with the largest margin to the boundary of ``R``.

The model is generic (:class:`EnclosureModel`: a batched right-hand side and interval bounds of
its Jacobians over a box); :class:`CSTREnclosureModel` is the paper's CSTR.

Modules (everything is importable from :mod:`plantsim.invariance` itself):

* :mod:`~plantsim.invariance.models` — :class:`JacobianBounds`, :class:`EnclosureModel`,
  :class:`CSTREnclosureModel`;
* :mod:`~plantsim.invariance.settings` — :class:`CISConfig`, :class:`FitConfig`;
* :mod:`~plantsim.invariance.grid` — :class:`Grid`, :func:`input_grid`;
* :mod:`~plantsim.invariance.enclosures` — :func:`successor_enclosures`, the Dormand–Prince
  coefficients, :func:`~plantsim.invariance.enclosures.growth_bound`,
  :func:`~plantsim.invariance.enclosures.matvec`;
* :mod:`~plantsim.invariance.fixed_point` — :func:`inner_fixed_point`,
  :func:`outer_fixed_point`, :func:`compute_cells`;
* :mod:`~plantsim.invariance.certificate` — :func:`certify`;
* :mod:`~plantsim.invariance.polytope_fit` — :func:`fit_polytope`;
* :mod:`~plantsim.invariance.backup` — :class:`BackupTable`, :class:`OutsideSetError`;
* :mod:`~plantsim.invariance.files` — :class:`InvariantSet`, :func:`load_set`, hashes;
* :mod:`~plantsim.invariance.compute` — :func:`compute_invariant_set` (the whole pipeline).
"""

from __future__ import annotations

from plantsim.invariance.backup import BackupTable, OutsideSetError
from plantsim.invariance.certificate import Certificate, certify
from plantsim.invariance.compute import compute_invariant_set
from plantsim.invariance.enclosures import (
    DP_A,
    DP_B,
    DP_C,
    DP_E,
    MAX_SQUARINGS,
    TAYLOR_ORDER,
    WIDEN0,
    Enclosures,
    growth_bound,
    matmul,
    matvec,
    successor_enclosures,
)
from plantsim.invariance.files import (
    FORMAT_VERSION,
    InvariantSet,
    SetMismatchError,
    config_hash,
    load_invariant_set,
    load_set,
    model_hash,
)
from plantsim.invariance.fixed_point import (
    CellSets,
    compute_cells,
    inner_fixed_point,
    outer_fixed_point,
    prefix_sum,
    rect_count,
)
from plantsim.invariance.grid import Grid, input_grid, input_halfwidth
from plantsim.invariance.models import (
    CSTREnclosureModel,
    EnclosureModel,
    JacobianBounds,
    ModelEvaluationError,
)
from plantsim.invariance.polytope_fit import (
    FitResult,
    fit_polytope,
)
from plantsim.invariance.settings import CISConfig, FitConfig

__all__ = [
    "DP_A",
    "DP_B",
    "DP_C",
    "DP_E",
    "FORMAT_VERSION",
    "MAX_SQUARINGS",
    "TAYLOR_ORDER",
    "WIDEN0",
    "BackupTable",
    "CISConfig",
    "CSTREnclosureModel",
    "CellSets",
    "Certificate",
    "EnclosureModel",
    "Enclosures",
    "FitConfig",
    "FitResult",
    "Grid",
    "InvariantSet",
    "JacobianBounds",
    "ModelEvaluationError",
    "OutsideSetError",
    "SetMismatchError",
    "certify",
    "compute_cells",
    "compute_invariant_set",
    "config_hash",
    "fit_polytope",
    "growth_bound",
    "inner_fixed_point",
    "input_grid",
    "input_halfwidth",
    "load_invariant_set",
    "load_set",
    "matmul",
    "matvec",
    "model_hash",
    "outer_fixed_point",
    "prefix_sum",
    "rect_count",
    "successor_enclosures",
]
