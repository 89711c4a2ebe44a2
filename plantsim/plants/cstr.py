"""The paper's CSTR (Sec. 5.1, Table 1) as a :class:`~plantsim.plants.base.PlantDefinition`.

States ``x = [c_A (mol/L), T (K)]``, input ``u = T_c (K)``, additive disturbance
``w = [w_cAf (mol/L), w_Tf (K)]`` on the feed concentration and temperature (``c_Af`` and ``T_f``
are parameters; ``w`` adds to them)::

    dc_A/dt = q/V (c_Af + w1 - c_A) - k0 exp(-E/(R T)) c_A
    dT/dt   = q/V (T_f + w2 - T) + (-dH)/(rho c_p) k0 exp(-E/(R T)) c_A + UA/(V rho c_p) (T_c - T)

Spec and parameter values are those of :mod:`plantsim.cstr` (:data:`~plantsim.cstr.CSTR_SPEC`,
:class:`~plantsim.cstr.CSTRParameters`); the hand-written numpy, CasADi and interval-Jacobian
versions there stay as independent oracles, and tests prove this definition agrees with them.

Example:
    >>> from plantsim.plants.cstr import CSTR
    >>> CSTR.numpy_rhs([0.8, 350.0], [300.0]).round(3)
    array([-0.6 , 62.75])
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Any

from plantsim.cstr import CSTR_SPEC, CSTRParameters
from plantsim.plants.base import EconomicCost, Parameter, PlantDefinition, ZoneSpec
from plantsim.plants.defaults import PlantDefaults

__all__ = [
    "CSTR",
    "CSTR_INITIAL_STATES",
    "LQR_INPUT_SCALE",
    "LQR_OPERATING_POINT",
    "LQR_STATE_SCALE",
    "PAPER_OPTIMUM",
    "cstr_definition_economic",
    "cstr_curve",
    "cstr_definition_rhs",
    "cstr_economic_optimum",
    "cstr_fmu",
    "cstr_parameters",
    "cstr_set_model",
]

_UNITS_DOCS = {
    "q": ("L/min", "feed and outlet flow rate"),
    "V": ("L", "reactor volume"),
    "k0": ("1/min", "Arrhenius pre-exponential factor"),
    "E_R": ("K", "activation energy over the gas constant, E/R"),
    "minus_dH": ("J/mol", "heat of reaction with its sign flipped, -dH (positive: exothermic)"),
    "rho": ("g/L", "density of the mixture"),
    "cp": ("J/(g K)", "heat capacity of the mixture"),
    "UA": ("J/(min K)", "heat transfer coefficient times area of the jacket"),
    "cAf": ("mol/L", "nominal feed concentration; the disturbance w1 adds to it"),
    "Tf": ("K", "nominal feed temperature; the disturbance w2 adds to it"),
}
_POSITIVE = {"low": 0.0, "low_open": True}
_RANGES: dict[str, dict[str, Any]] = {  # physical ranges; -dH may take either sign
    "q": _POSITIVE,
    "V": _POSITIVE,
    "k0": _POSITIVE,
    "E_R": _POSITIVE,
    "rho": _POSITIVE,
    "cp": _POSITIVE,
    "UA": _POSITIVE,
    "cAf": {"low": 0.0},
    "Tf": _POSITIVE,
}

LQR_STATE_SCALE = (0.05, 1.0)
"""The CSTR's LQR: acceptable deviations of c_A (mol/L) and T (K) (Bryson weights)."""
LQR_INPUT_SCALE = (5.0,)
"""The CSTR's LQR: acceptable deviation of T_c (K)."""
LQR_OPERATING_POINT = (("T", 350.0),)
"""The CSTR's LQR regulates to the steady state at T = 350 K."""
CSTR_INITIAL_STATES = ((0.30, 354.0), (0.45, 346.0), (0.65, 351.0), (0.25, 349.0), (0.70, 345.5))
"""The CSTR demo's initial states (c_A mol/L, T K): spread over X, two outside the CIS."""


def cstr_parameters(params: CSTRParameters | None = None) -> tuple[Parameter, ...]:
    """The fields of :class:`~plantsim.cstr.CSTRParameters` as :class:`Parameter` s, in field
    order (paper Table 1 by default)."""
    params = params or CSTRParameters()
    return tuple(
        Parameter(f.name, getattr(params, f.name), *_UNITS_DOCS[f.name], **_RANGES.get(f.name, {}))
        for f in fields(CSTRParameters)
    )


def cstr_definition_rhs(x: Any, u: Any, w: Any, p: Any, m: Any) -> tuple[Any, Any]:
    """``dx/dt`` of the CSTR (mol/(L min), K/min) in the ``rhs(x, u, w, p, m)`` form."""
    cA, T, Tc = x[0], x[1], u[0]
    rate = p.k0 * m.exp(-p.E_R / T) * cA  # reaction rate (mol/(L min))
    d_cA = p.q / p.V * (p.cAf + w[0] - cA) - rate
    d_T = (
        p.q / p.V * (p.Tf + w[1] - T)
        + p.minus_dH / (p.rho * p.cp) * rate
        + p.UA / (p.V * p.rho * p.cp) * (Tc - T)
    )
    return d_cA, d_T


def cstr_fmu() -> Path:
    """The CSTR's own FMU, hand-written (:func:`plantsim.fmu_plant.cstr_fmu_path`:
    ``$PLANTSIM_CSTR_FMU`` or ``build/fmu/CSTR.fmu``)."""
    from plantsim.fmu_plant import cstr_fmu_path

    return cstr_fmu_path()


def cstr_set_model(definition: PlantDefinition) -> Any:
    """The hand-derived :class:`~plantsim.invariance.CSTREnclosureModel` (exact Jacobian ranges)
    with ``definition``'s parameter values: the CSTR's set model."""
    from plantsim.invariance import CSTREnclosureModel

    return CSTREnclosureModel(_cstr_params(definition), definition.spec)


def _cstr_params(definition: PlantDefinition) -> Any:
    from plantsim.cstr import CSTRParameters

    return CSTRParameters(**{prm.name: prm.value for prm in definition.parameters})


def cstr_economic_optimum(polytope: Any, definition: PlantDefinition) -> Any:
    """Paper eq. (ss_opt) over ``polytope`` with ``definition``'s parameters
    (:func:`plantsim.economics.cstr_economic_steady_state`: started on the closed-form curve)."""
    from plantsim.economics import cstr_economic_steady_state

    return cstr_economic_steady_state(polytope, _cstr_params(definition), definition.spec)


def cstr_curve(T: Any, definition: PlantDefinition) -> Any:
    """``c_A`` of the CSTR's steady states at temperatures ``T`` (closed form,
    :func:`plantsim.economics.cstr_steady_state_curve`)."""
    from plantsim.economics import cstr_steady_state_curve

    return cstr_steady_state_curve(T, _cstr_params(definition))[0]


PAPER_OPTIMUM = {"x": [0.41, 354.98], "u": [298.68]}
"""Paper Sec. 6.5: the optimum of eq. (ss_opt)."""


def cstr_definition_economic(x: Any, u: Any, p: Any, m: Any) -> Any:
    """The paper's economic performance ``l_e = 100 (1 - c_A) V`` (Sec. 6.4; score units per
    step, 100 per mol of A converted in the reactor volume ``V``), in the ``fn(x, u, p, m)`` form
    of :class:`~plantsim.plants.base.EconomicCost`; the same operations, in the same order, as
    :class:`plantsim.rewards.CSTREconomic`."""
    return 100.0 * (1.0 - x[0]) * p.V


CSTR = PlantDefinition(
    name="cstr",
    spec=CSTR_SPEC,
    parameters=cstr_parameters(),
    rhs=cstr_definition_rhs,
    citation=(
        "S. Bo, B. T. Agyeman, X. Yin, J. Liu, Control invariant set enhanced safe "
        "reinforcement learning: improved sampling efficiency, guaranteed stability and "
        "robustness, Sec. 5.1 and Table 1 (the classic exothermic first-order CSTR)"
    ),
    doc="Exothermic CSTR A -> B with a cooling jacket; states c_A, T; input T_c.",
    set_settings={"fit": {"adaptive": False}},  # the presets' direction counts are the CSTR's
    economic=EconomicCost(
        fn=cstr_definition_economic,
        unit="score units per step (100 per mol of A converted in V)",
        doc="l_e = 100 (1 - c_A) V: A converted in the reactor volume (paper Sec. 6.4)",
        citation="the paper, Sec. 6.4 (the reward of eq. reward_eco_stoc and Table 4's L_e)",
        vertex_minimum=True,  # linear in c_A, independent of T_c
    ),
    zone=ZoneSpec(
        low=(None, 348.0),
        high=(None, 352.0),
        weight=300.0,
        doc="the paper's temperature zone 348-352 K (eq. reward_zone_stoc, -300 per K^2)",
    ),
    defaults=PlantDefaults(
        title="CSTR",
        lqr_state_scale=LQR_STATE_SCALE,
        lqr_input_scale=LQR_INPUT_SCALE,
        lqr_operating_point=LQR_OPERATING_POINT,
        initial_states=CSTR_INITIAL_STATES,
        fmu=cstr_fmu,
        set_model=cstr_set_model,
        economic_optimum=cstr_economic_optimum,
        reference_optimum=PAPER_OPTIMUM,
        steady_state_curve=cstr_curve,
    ),
)
"""The paper's CSTR."""
