"""plantsim: plants, models, invariant sets and environments for safe RL in process control."""

from plantsim.cstr import CSTR_SPEC, CSTRParameters, cstr_jacobian, cstr_rhs
from plantsim.plant import BatchPlant, Plant
from plantsim.spec import Box, PlantSpec, SpecError

__all__ = [
    "Box",
    "BatchPlant",
    "CSTR_SPEC",
    "CSTRParameters",
    "Plant",
    "PlantSpec",
    "SpecError",
    "cstr_jacobian",
    "cstr_rhs",
]
__version__ = "0.1.0"
