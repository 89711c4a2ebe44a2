"""How a plant's equations are written: the signature ``rhs(x, u, w, p, m)`` and its ``p``, ``m``.

``p`` gives the parameter values by attribute (:class:`ParameterValues`: floats, or CasADi SX
symbols when the equations are traced with symbolic parameters); ``m`` is a math namespace,
:data:`NUMPY_MATH` for numpy evaluation or :data:`CASADI_MATH` for CasADi (the same names,
:data:`MATH_NAMES`, and ``m.pi``). See :mod:`plantsim.plants.base` for the whole convention.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

__all__ = ["CASADI_MATH", "MATH_NAMES", "NUMPY_MATH", "RHS", "ParameterValues"]

RHS = Callable[[Any, Any, Any, Any, Any], Sequence[Any]]
"""``rhs(x, u, w, p, m) -> sequence of n_x expressions`` (see :mod:`plantsim.plants.base`)."""


MATH_NAMES = (
    "exp",
    "log",
    "sqrt",
    "sin",
    "cos",
    "tan",
    "tanh",
    "sinh",
    "cosh",
    "atan",
    "power",
    "fabs",
    "fmin",
    "fmax",
    "expm1",
    "log1p",
)
"""The functions of a math namespace ``m`` (besides the constant ``m.pi``)."""

NUMPY_MATH = SimpleNamespace(
    **{n: getattr(np, "arctan" if n == "atan" else n) for n in MATH_NAMES}, pi=math.pi
)
"""The math namespace ``m`` for numpy evaluation."""

CASADI_MATH = SimpleNamespace(**{n: getattr(ca, n) for n in MATH_NAMES}, pi=math.pi)
"""The math namespace ``m`` for CasADi (SX) evaluation; same names as :data:`NUMPY_MATH`."""


class ParameterValues:
    """Parameter values by attribute (``p.UA``); an unknown name raises ``AttributeError``
    listing the valid ones."""

    def __init__(self, values: Mapping[str, Any]) -> None:
        self.__dict__.update(values)
        object.__setattr__(self, "_names", tuple(values))

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        raise AttributeError(
            f"unknown parameter {name!r}; this plant has: {', '.join(self.__dict__['_names'])}"
        )

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("parameter values are read-only")

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={self.__dict__[k]!r}" for k in self.__dict__["_names"])
        return f"ParameterValues({inner})"
