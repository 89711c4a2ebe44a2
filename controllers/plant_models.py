"""What the controllers and checks build from a resolved plant: models, backup LQR, FMU instances.

Every function takes the :class:`~plantsim.plant_config.ResolvedPlant` a study resolved. The
paper's CSTR (any parameters, FMU or binding) keeps its hand-written parts — the CasADi model of
:func:`plantsim.model.cstr_model`, the closed-form sensitivity model the sound check runs in C —
so its numbers do not depend on the generic paths; any other plant takes its definition's.

Example:
    >>> from plantsim.plant_config import resolve_plant
    >>> rp = resolve_plant()
    >>> is_cstr(rp), cstr_parameters(rp) is None
    (True, True)
    >>> backup_lqr(rp).spec.name
    'cstr'
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from plantsim.plant_config import ResolvedPlant

__all__ = [
    "backup_lqr",
    "controller_model",
    "cstr_parameters",
    "is_cstr",
    "model_plant",
    "sensitivity_model",
]


def is_cstr(plant: ResolvedPlant) -> bool:
    """Whether ``plant`` is the paper's CSTR (any parameters, FMU or binding): the plant whose
    checks have fast paths (the C sound check, :class:`~controllers.safety.HybridLinearizer`)."""
    return plant.name == "cstr"


def cstr_parameters(plant: ResolvedPlant) -> Any:
    """The CSTR parameters of ``plant`` (a :class:`~plantsim.cstr.CSTRParameters`), or None for
    the paper's plant (the fast paths' own defaults)."""
    if plant.config.is_default:
        return None
    from plantsim.cstr import CSTRParameters

    return CSTRParameters(**plant.parameters)


def model_plant(plant: ResolvedPlant) -> Any:
    """A fresh FMU instance reserved for a check's predictions (never the loop's plant)."""
    if plant.config.is_default:
        from plantsim.fmu_plant import cstr_plant

        return cstr_plant()
    return plant.plant()


def controller_model(plant: ResolvedPlant) -> Any:
    """The CasADi model the controllers use (LQR backup, MPC, CasADi linearizer): for the CSTR
    the hand-written :func:`plantsim.model.cstr_model` with the plant's parameters, for any other
    plant its definition's model."""
    if is_cstr(plant):
        from plantsim.model import cstr_model

        params = cstr_parameters(plant)
        if params is None:
            return cstr_model()
        return cstr_model(params, dt=plant.spec.dt)
    return plant.model()


def backup_lqr(plant: ResolvedPlant) -> Any:
    """The supervisor's backup controller: the saturated LQR of
    :func:`controllers.lqr.default_lqr_config` on :func:`controller_model`."""
    from controllers.lqr import LQRController, default_lqr_config

    if is_cstr(plant):
        return LQRController(controller_model(plant))
    return LQRController(controller_model(plant), default_lqr_config(plant.spec))


def sensitivity_model(plant: ResolvedPlant) -> Any:
    """The sound check's model: for the CSTR its closed forms with the plant's parameters
    (:class:`~controllers.safety.CSTRSensitivityModel`, which the C backend runs), for any other
    plant its :class:`~plantsim.plants.base.DerivedSensitivityModel` (generated C or numpy)."""
    from controllers.safety.sensitivity import CSTRSensitivityModel

    if is_cstr(plant):
        params = cstr_parameters(plant)
        if params is None:
            return CSTRSensitivityModel()
        return CSTRSensitivityModel(params, plant.spec)
    return plant.definition.sensitivity_model()
