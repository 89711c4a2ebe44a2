"""Plants written once: a :class:`PlantDefinition` per plant, and a registry of them.

A plant is its spec, its named parameters and one right-hand side
``rhs(x, u, w, p, m) -> n_x expressions`` (:mod:`plantsim.plants.base`,
:mod:`plantsim.plants.equations`); numpy and CasADi forms, Jacobians, a
:class:`plantsim.model.CasadiModel` and an enclosure model with automatically derived interval
Jacobian bounds (for invariant sets) all come from that one function
(:mod:`plantsim.plants.derived`, :mod:`plantsim.plants.intervals`); the commands' per-plant
defaults come with it (:class:`PlantDefaults`). Built in: every module-level definition of a
module in this package (:func:`plantsim.plants.routes.builtin_definitions`) — ``"cstr"`` (the
paper's CSTR) and ``"van_de_vusse"`` (the isothermal Van de Vusse reactor); a new built-in plant
is one new file here.

Define your own plant — here a tank draining through an orifice,
``dh/dt = (q + w - k sqrt(h)) / A``:

    >>> import numpy as np
    >>> from plantsim.plants import Parameter, PlantDefinition, get_plant, register_plant
    >>> from plantsim.spec import Box, PlantSpec
    >>> spec = PlantSpec(
    ...     name="tank", state_names=("h",), state_units=("m",),
    ...     input_names=("q",), input_units=("m3/min",),
    ...     disturbance_names=("q_in",), disturbance_units=("m3/min",),
    ...     X=Box((0.5,), (2.0,)), U=Box((0.0,), (1.0,)), W=Box((-0.05,), (0.05,)), dt=0.5,
    ... )
    >>> tank = PlantDefinition(
    ...     name="tank", spec=spec,
    ...     parameters=(Parameter("A", 2.0, "m2", "cross-section"),
    ...                 Parameter("k", 0.5, "m2.5/min", "orifice coefficient")),
    ...     rhs=lambda x, u, w, p, m: [(u[0] + w[0] - p.k * m.sqrt(x[0])) / p.A],
    ... )
    >>> register_plant(tank)
    >>> get_plant("tank").numpy_rhs([[1.0]], [0.5]).tolist()
    [[0.0]]
    >>> jb = tank.enclosure_model().jacobian_bounds(  # sound interval bounds of d f / d h
    ...     np.array([[1.0]]), np.array([[1.21]]), np.array([[0.5]]), np.array([[0.5]]),
    ...     np.zeros((1, 1)), np.zeros((1, 1)))
    >>> bool(jb.jx_lo[0, 0, 0] <= -0.125 and jb.jx_hi[0, 0, 0] >= -0.125 / 1.1)
    True
    >>> from plantsim.plants import unregister_plant
    >>> unregister_plant("tank")

Registry: :func:`get_plant`, :func:`register_plant`, :func:`available_plants`,
:func:`unregister_plant`. :func:`get_plant` also takes the routes of :mod:`plantsim.plants.routes`
(``path/to/my_plant.py``, ``package.module:NAME``, an installed ``plantsim.plants`` entry point),
loading and registering the plant on first use; an unknown name raises :class:`PlantError`
listing the available plants and the three routes.
"""

from __future__ import annotations

from plantsim.plants.base import Parameter, PlantDefinition, PlantError
from plantsim.plants.cstr import CSTR
from plantsim.plants.defaults import PlantDefaults
from plantsim.plants.derived import DerivedEnclosureModel
from plantsim.plants.equations import CASADI_MATH, NUMPY_MATH, ParameterValues
from plantsim.plants.intervals import IntervalError, IntervalFunction
from plantsim.plants.routes import ROUTES_HELP, builtin_definitions, entry_point_names, load_route
from plantsim.plants.van_de_vusse import VAN_DE_VUSSE

__all__ = [
    "CASADI_MATH",
    "CSTR",
    "DerivedEnclosureModel",
    "IntervalError",
    "IntervalFunction",
    "NUMPY_MATH",
    "Parameter",
    "ParameterValues",
    "PlantDefaults",
    "PlantDefinition",
    "PlantError",
    "VAN_DE_VUSSE",
    "available_plants",
    "definition_for",
    "get_plant",
    "register_plant",
    "unregister_plant",
]

_BUILTIN: dict[str, PlantDefinition] = {d.name: d for d in builtin_definitions()}
_REGISTRY: dict[str, PlantDefinition] = dict(_BUILTIN)
_ROUTES: dict[str, PlantDefinition] = {}  # route text -> the definition it loaded


def available_plants() -> tuple[str, ...]:
    """Names of the registered plants and of the installed packages' ones (entry points),
    sorted."""
    return tuple(sorted(set(_REGISTRY) | set(entry_point_names())))


def _unknown(name: object) -> PlantError:
    return PlantError(
        f"unknown plant {name!r}; available: {', '.join(available_plants())}; {ROUTES_HELP}"
    )


def get_plant(name: str) -> PlantDefinition:
    """The plant ``name`` names: a registered plant, or a route of :mod:`plantsim.plants.routes`
    (a ``.py`` file, ``package.module:NAME``, an entry point), loaded and registered under the
    definition's own name on first use.

    Raises:
        PlantError: no such plant (the message lists the available ones and the routes), or the
            route's file or module fails to load or clashes with a registered plant.
    """
    if not isinstance(name, str):
        raise _unknown(name)
    defn = _REGISTRY.get(name) or _ROUTES.get(name)
    if defn is not None:
        return defn
    defn = load_route(name)
    if defn is None:
        raise _unknown(name)
    register_plant(defn)
    _ROUTES[name] = defn
    return defn


def definition_for(plant: object) -> PlantDefinition | None:
    """``plant`` itself if it is a :class:`PlantDefinition`; for a spec, the registered plant of
    the spec's name whose spec has that name too; else None."""
    if isinstance(plant, PlantDefinition):
        return plant
    name = getattr(plant, "name", None)
    defn = _REGISTRY.get(name) if isinstance(name, str) else None
    return defn if defn is not None and defn.spec.name == name else None


def register_plant(defn: PlantDefinition, *, replace: bool = False) -> None:
    """Add ``defn`` under ``defn.name``.

    Raises:
        PlantError: ``defn`` is not a :class:`PlantDefinition`, or another plant of that name is
            registered and ``replace`` is False (built-in plants are never replaced).
    """
    if not isinstance(defn, PlantDefinition):
        raise PlantError(f"register_plant takes a PlantDefinition, got {type(defn).__name__}")
    old = _REGISTRY.get(defn.name)
    if old is not None and old is not defn:
        if defn.name in _BUILTIN:
            raise PlantError(f"plant {defn.name!r} is built in and cannot be replaced")
        if not replace:
            raise PlantError(
                f"a plant named {defn.name!r} is already registered; pass replace=True to "
                "replace it"
            )
    _REGISTRY[defn.name] = defn


def unregister_plant(name: str) -> None:
    """Remove a plant added by :func:`register_plant`.

    Raises:
        PlantError: unknown name, or a built-in plant.
    """
    if name in _BUILTIN:
        raise PlantError(f"plant {name!r} is built in and cannot be removed")
    if name not in _REGISTRY:
        raise _unknown(name)
    for route in [r for r, d in _ROUTES.items() if d is _REGISTRY[name]]:
        del _ROUTES[route]
    del _REGISTRY[name]
