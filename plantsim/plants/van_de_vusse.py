"""The isothermal Van de Vusse reactor (A -> B -> C, 2A -> D) as a plant definition.

A CSTR with the Van de Vusse reaction scheme at constant temperature; the product wanted is B.
States ``x = [c_A, c_B]`` (mol/L), input ``u = D = F/V``, the dilution rate (**1/min**),
disturbance ``w = [w_cAf]`` (mol/L) added to the feed concentration ``c_Af``::

    dc_A/dt = D (c_Af + w - c_A) - k1 c_A - k3 c_A^2
    dc_B/dt = -D c_B + k1 c_A - k2 c_B

Constants (the widely used isothermal set): ``k1 = 5/6 1/min``, ``k2 = 5/3 1/min``,
``k3 = 1/6 L/(mol min)``, ``c_Af = 10 mol/L``. Source: B. W. Bequette, *Process Control:
Modeling, Design, and Simulation*, Prentice Hall (2003), the isothermal Van de Vusse CSTR example
(also used by P. B. Sistu and B. W. Bequette, Chem. Eng. Sci. 50 (1995) 921-936); reaction scheme
from J. G. van de Vusse, Chem. Eng. Sci. 19 (1964) 994-997. Check of these values: at
``D = 4/7 1/min`` the steady state is ``c_A = 3 mol/L``, ``c_B = 1.117 mol/L`` (the operating
point of that example; reproduced by :data:`VAN_DE_VUSSE`'s ``numpy_rhs`` vanishing there, tested).

The steady-state yield of B is largest at ``D* = 1.2921 1/min`` with ``c_A* = 4.4949``,
``c_B* = 1.2660 mol/L`` (computed from the closed-form steady state). Both eigenvalues of the
Jacobian, ``-(D + k1 + 2 k3 c_A)`` and ``-(D + k2)``, are negative: the reactor is open-loop
stable; what the invariant set captures is which states can be *kept* inside the box ``X``
around the optimum with a bounded dilution rate, despite the feed disturbance.

Spec: ``X = [3.0, 6.0] x [1.2, 1.3] mol/L`` (a box around the optimum that asks for at least
95% of the best ``c_B``), ``U = [0.5, 3.0] 1/min``, ``|w| <= 0.5 mol/L`` (5% of ``c_Af``),
``dt = 0.1 min``. The CIS is non-trivial: low ``c_A`` is lost (most at low ``c_B``), because
there ``c_B`` falls for every dilution rate small enough while holding ``c_A`` takes a large one.
Measured with :func:`plantsim.invariance.compute_invariant_set` on a 40 x 40 grid, 21 inputs,
3 substeps: the CIS cells cover 83% of ``X`` (RCIS: 70%) and the certified polytope 93% of them
(RCIS: 90%).

Polytope fit: use axis-aligned facets, ``FitConfig(n_directions=4)``. With slanted facets
(16-64 directions, 24 x 24 to 40 x 40 grids) the greedy cut of the fit failed every time: it
chases the corner between the left facet and a slanted one, where the admissible dilution rates
form a window of ~0.05 1/min, one column at a time until the polytope is empty. The cells
themselves are unaffected.

Economics (for the objectives study): the stage cost is the **production rate of B**,
``l_e = 1000 D c_B`` — the molar flow of the product leaving the reactor per litre of reactor,
``F c_B / V = D c_B`` (mol/(L min)), times 1,000 score units per mol/(L min) (our scale: about
2,000 per step near the optimum, the order of the CSTR's ``l_e``). Producing B is what the
Van de Vusse scheme is about (van de Vusse 1964 compares reactor types by the yield of the
intermediate B); the production rate ``F c_B`` is the usual economic objective of a CSTR that
makes an intermediate product, and the one the "economic" objective maximises here. It trades
against concentration: ``c_B`` is largest at ``D* = 1.29 1/min``, ``D c_B`` grows with ``D``
along the steady states (at ``D = 2.0``: ``c_B = 1.219``, ``D c_B = 2.44``), so over the sets the
optimum sits on the lower ``c_B`` boundary, as the CSTR's sits on ``T = 355 K``. Bilinear in
``(c_B, D)``: its minimum over a polytope times ``U`` is at vertices (exact objective checks).
The operating **zone** is ``c_B >= 1.24 mol/L`` (a product-concentration specification, our
choice), penalised in economic-zone by ``-2e5 (1.24 - c_B)^2`` (320 per step at ``c_B = 1.2``).

Example:
    >>> from plantsim.plants.van_de_vusse import VAN_DE_VUSSE
    >>> VAN_DE_VUSSE.numpy_rhs([3.0, 1.1170], [4.0 / 7.0]).round(3)
    array([0., 0.])
"""

from __future__ import annotations

from typing import Any

from plantsim.plants.base import EconomicCost, Parameter, PlantDefinition, ZoneSpec
from plantsim.spec import Box, PlantSpec

__all__ = ["VAN_DE_VUSSE", "VAN_DE_VUSSE_SPEC", "van_de_vusse_economic", "van_de_vusse_rhs"]

VAN_DE_VUSSE_SPEC = PlantSpec(
    name="van_de_vusse",
    state_names=("cA", "cB"),
    state_units=("mol/L", "mol/L"),
    input_names=("D",),
    input_units=("1/min",),
    disturbance_names=("cAf",),
    disturbance_units=("mol/L",),
    X=Box((3.0, 1.2), (6.0, 1.3)),
    U=Box((0.5,), (3.0,)),
    W=Box((-0.5,), (0.5,)),
    dt=0.1,
)


def van_de_vusse_rhs(x: Any, u: Any, w: Any, p: Any, m: Any) -> tuple[Any, Any]:
    """``dx/dt`` (mol/(L min)) in the ``rhs(x, u, w, p, m)`` form."""
    cA, cB, D = x[0], x[1], u[0]
    d_cA = D * (p.cAf + w[0] - cA) - p.k1 * cA - p.k3 * cA * cA
    d_cB = -D * cB + p.k1 * cA - p.k2 * cB
    return d_cA, d_cB


def van_de_vusse_economic(x: Any, u: Any, p: Any, m: Any) -> Any:
    """The production rate of B, ``l_e = 1000 D c_B`` (score units per step; ``D c_B = F c_B / V``
    in mol/(L min)), in the ``fn(x, u, p, m)`` form of
    :class:`~plantsim.plants.base.EconomicCost`."""
    return 1000.0 * u[0] * x[1]


VAN_DE_VUSSE = PlantDefinition(
    name="van_de_vusse",
    spec=VAN_DE_VUSSE_SPEC,
    parameters=(
        Parameter("k1", 5.0 / 6.0, "1/min", "rate constant of A -> B", low=0.0),
        Parameter("k2", 5.0 / 3.0, "1/min", "rate constant of B -> C", low=0.0),
        Parameter("k3", 1.0 / 6.0, "L/(mol min)", "rate constant of 2A -> D", low=0.0),
        Parameter("cAf", 10.0, "mol/L", "nominal feed concentration of A; w adds to it", low=0.0),
    ),
    rhs=van_de_vusse_rhs,
    citation=(
        "B. W. Bequette, Process Control: Modeling, Design, and Simulation, Prentice Hall, "
        "2003 (isothermal Van de Vusse CSTR example); P. B. Sistu, B. W. Bequette, Chem. Eng. "
        "Sci. 50 (1995) 921-936; J. G. van de Vusse, Chem. Eng. Sci. 19 (1964) 994-997"
    ),
    doc="Isothermal CSTR with A -> B -> C, 2A -> D; states c_A, c_B; input the dilution rate.",
    set_settings={"fit": {"n_directions": 4}},  # slanted facets fail here: see "Polytope fit"
    economic=EconomicCost(
        fn=van_de_vusse_economic,
        unit="score units per step (1,000 per mol/(L min) of B produced)",
        doc="l_e = 1000 D c_B: the production rate of B, F c_B / V",
        citation=(
            "the production rate of the intermediate B, F c_B / V (van de Vusse, Chem. Eng. "
            "Sci. 19 (1964) 994-997: B is the product the scheme is run for); the weight 1,000 "
            "is ours"
        ),
        vertex_minimum=True,  # bilinear in (c_B, D)
    ),
    zone=ZoneSpec(
        low=(None, 1.24),
        high=(None, None),
        weight=2.0e5,
        doc="c_B >= 1.24 mol/L, a product-concentration specification (our choice)",
    ),
)
"""The isothermal Van de Vusse reactor."""
