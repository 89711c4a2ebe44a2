"""The registry of safety checks: each check by name, with its factory, options and timing variants.

A check module registers its check once, at import (in the style of safe-control-gym's
``register(id, entry_point, config)``)::

    register_check(
        "closed-form",
        _closed_form,  # (plant: ResolvedPlant, region: Polytope, **options) -> SafetyCheck
        options=("linearizer",),
        timing=(TimingVariant("closed-form"), ...),
    )

and :func:`make_check` builds any registered check for a plant by that name. The package
(:mod:`controllers.safety`) imports its check modules in a fixed order — ``nominal``,
``closed-form``, ``milp``, ``sound`` — which is the order of :func:`available_checks` and of the
timing study's rows (:func:`timing_variants`). A new check is one module that calls
:func:`register_check` (imported by the package, or by user code before :func:`make_check`).

Example:
    >>> from plantsim.cstr import CSTR_SPEC
    >>> from plantsim.plant_config import resolve_plant
    >>> from plantsim.sets import Polytope
    >>> available_checks()
    ('nominal', 'closed-form', 'milp', 'sound')
    >>> check = make_check("closed-form", Polytope.from_box(CSTR_SPEC.X), plant=resolve_plant())
    >>> bool(check.check([0.5, 350.0], [300.0]).safe[0])
    True
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from controllers.plant_models import is_cstr
from plantsim.errors import ConfigError

if TYPE_CHECKING:
    from controllers.safety.base import SafetyCheck
    from plantsim.plant_config import ResolvedPlant
    from plantsim.sets import Polytope

__all__ = [
    "CheckEntry",
    "TimingVariant",
    "available_checks",
    "check_entry",
    "make_check",
    "register_check",
    "timing_variants",
    "unregister_check",
]

CheckFactory = Callable[..., "SafetyCheck"]
"""``(plant: ResolvedPlant, region: Polytope, **options) -> SafetyCheck``."""


@dataclass(frozen=True)
class TimingVariant:
    """One row of the timing study (:mod:`studies.timing`): a check built with given options.

    Attributes:
        name: the row's name (a key of the timing results).
        options: the options passed to the check's factory.
        cstr: ``True``: timed for the paper's CSTR only (its C fast paths); ``False``: only for
            other plants (in the place of a CSTR-only row); ``None``: for every plant.
    """

    name: str
    options: Mapping[str, Any] = field(default_factory=dict)
    cstr: bool | None = None

    def applies(self, plant: ResolvedPlant) -> bool:
        """Whether this row is timed for ``plant``."""
        return self.cstr is None or self.cstr == is_cstr(plant)


@dataclass(frozen=True)
class CheckEntry:
    """A registered check.

    Attributes:
        name: the check's name (``make_check(name, ...)``).
        factory: ``(plant, region, **options) -> SafetyCheck``; it gives the check its own model
            instances (never the loop's plant).
        options: the names of the options the factory takes.
        timing: the check's rows in the timing study, in order.
    """

    name: str
    factory: CheckFactory
    options: tuple[str, ...] = ()
    timing: tuple[TimingVariant, ...] = ()


_REGISTRY: dict[str, CheckEntry] = {}


def register_check(
    name: str,
    factory: CheckFactory,
    *,
    options: tuple[str, ...] = (),
    timing: tuple[TimingVariant, ...] | None = None,
    replace: bool = False,
) -> CheckEntry:
    """Register a check under ``name``; its timing rows default to one row ``name``, no options.

    ``replace=True`` replaces a check of that name in its place (its order is kept).

    Raises:
        ConfigError: ``name`` is empty or already registered (and ``replace`` is False),
            ``factory`` is not callable, or a timing row passes an option the check does not
            take.
    """
    if not isinstance(name, str) or not name:
        raise ConfigError(f"a check's name must be a non-empty string, got {name!r}")
    if name in _REGISTRY and not replace:
        raise ConfigError(
            f"a check named {name!r} is already registered; pass replace=True to replace it"
        )
    if not callable(factory):
        raise ConfigError(f"the factory of check {name!r} is not callable: {factory!r}")
    options = tuple(options)
    rows = (TimingVariant(name),) if timing is None else tuple(timing)
    for row in rows:
        bad = sorted(set(row.options) - set(options))
        if bad:
            raise ConfigError(
                f"timing row {row.name!r} of check {name!r} passes option(s) "
                f"{', '.join(bad)} the check does not take"
            )
    rows = tuple(TimingVariant(r.name, MappingProxyType(dict(r.options)), r.cstr) for r in rows)
    entry = CheckEntry(name, factory, options, rows)
    _REGISTRY[name] = entry
    return entry


def unregister_check(name: str) -> None:
    """Remove the check ``name``.

    Raises:
        ConfigError: no check of that name.
    """
    check_entry(name)
    del _REGISTRY[name]


def available_checks() -> tuple[str, ...]:
    """The registered checks' names, in registration order."""
    return tuple(_REGISTRY)


def check_entry(name: str) -> CheckEntry:
    """The registered check ``name``.

    Raises:
        ConfigError: no check of that name (the registered ones are named).
    """
    entry = _REGISTRY.get(name)
    if entry is None:
        raise ConfigError(f"unknown check {name!r}; choose one of: {', '.join(_REGISTRY)}")
    return entry


def make_check(name: str, region: Polytope, *, plant: ResolvedPlant, **options: Any) -> SafetyCheck:
    """The check ``name`` on ``region`` for ``plant``, built by its registered factory.

    Raises:
        ConfigError: an unknown check, or an option the check does not take (named, with the
            ones it takes); the factory's own errors (e.g. an unknown linearizer).
    """
    entry = check_entry(name)
    bad = [k for k in options if k not in entry.options]
    if bad:
        takes = ", ".join(entry.options) if entry.options else "none"
        raise ConfigError(
            f"check {name!r} takes no option {', '.join(map(repr, bad))}; its options: {takes}"
        )
    return entry.factory(plant, region, **options)


def timing_variants(plant: ResolvedPlant) -> tuple[tuple[str, str, dict[str, Any]], ...]:
    """``(row name, check name, options)`` of every registered check's timing rows that apply to
    ``plant``, in registration order."""
    return tuple(
        (row.name, entry.name, dict(row.options))
        for entry in _REGISTRY.values()
        for row in entry.timing
        if row.applies(plant)
    )
