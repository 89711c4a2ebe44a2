"""Where a plant definition comes from: the built-in modules, a file, a module, an entry point.

A *route* is the text ``--plant`` takes (and :class:`~plantsim.plant_config.PlantConfig` records,
so that worker processes resolve the same plant):

* a registered name (``cstr``);
* ``path/to/my_plant.py`` — a Python file defining a module-level
  :class:`~plantsim.plants.base.PlantDefinition` (``path/to/file.py:NAME`` picks one of several);
* ``package.module:NAME`` — the module-level variable ``NAME`` of an importable module;
* the name of an entry point in the ``plantsim.plants`` group of an installed package
  (``[project.entry-points."plantsim.plants"] my_plant = "my_pkg.plants:MY_PLANT"``), whose
  target is a definition.

Built-in plants are found by :func:`builtin_definitions`: every module of ``plantsim/plants/``
(not starting with ``_``) is imported and each module-level ``PlantDefinition`` in it is a
built-in plant; adding a plant is adding its file.

Example:
    >>> is_file_route("plants/two_tank.py"), is_module_route("my_pkg.plants:TANK")
    (True, True)
    >>> is_file_route("cstr") or is_module_route("cstr")
    False
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import pkgutil
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

from plantsim.errors import PlantError

__all__ = [
    "ENTRY_POINT_GROUP",
    "ROUTES_HELP",
    "absolute_file_route",
    "builtin_definitions",
    "entry_point_names",
    "is_file_route",
    "is_module_route",
    "load_route",
    "source_file",
]

ENTRY_POINT_GROUP = "plantsim.plants"
"""The entry-point group installed packages register their plant definitions in."""

ROUTES_HELP = (
    "a plant of your own: --plant path/to/my_plant.py (a file defining a PlantDefinition), "
    "--plant package.module:NAME, or an installed package's 'plantsim.plants' entry point"
)
"""The three routes to a plant that is not built in, in words (for error messages and help)."""


def _split_file(route: str) -> tuple[str, str | None]:
    """``"a/b.py:NAME"`` -> ``("a/b.py", "NAME")``; ``"a/b.py"`` -> ``("a/b.py", None)``."""
    head, sep, tail = route.rpartition(":")
    if sep and head.endswith(".py") and tail.isidentifier():
        return head, tail
    return route, None


def is_file_route(route: str) -> bool:
    """Whether ``route`` names a Python file (``*.py``, optionally ``:NAME``)."""
    return isinstance(route, str) and _split_file(route)[0].endswith(".py")


def is_module_route(route: str) -> bool:
    """Whether ``route`` is ``package.module:NAME``."""
    if not isinstance(route, str) or is_file_route(route):
        return False
    mod, sep, name = route.partition(":")
    return bool(sep) and name.isidentifier() and all(p.isidentifier() for p in mod.split("."))


def absolute_file_route(route: str) -> str:
    """``route`` with a relative plant file made absolute (from the current folder), if that
    file exists; any other route unchanged."""
    if not is_file_route(route):
        return route
    text, name = _split_file(route)
    path = Path(text).expanduser()
    if path.is_absolute() or not path.is_file():
        return route
    return str(path.resolve()) + (f":{name}" if name else "")


def _definitions_in(module: ModuleType) -> dict[str, Any]:
    """The module-level plant definitions of ``module``, by variable name."""
    from plantsim.plants.base import PlantDefinition

    return {k: v for k, v in vars(module).items() if isinstance(v, PlantDefinition)}


def builtin_definitions() -> list[Any]:
    """Every module-level :class:`PlantDefinition` of the modules of ``plantsim/plants/``, in
    module order, each once."""
    import plantsim.plants as pkg

    out: list[Any] = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{pkg.__name__}.{info.name}")
        for defn in _definitions_in(module).values():
            if all(defn is not d for d in out):
                out.append(defn)
    return out


def entry_point_names() -> tuple[str, ...]:
    """Names of the installed packages' plants (the ``plantsim.plants`` entry points), sorted."""
    from importlib.metadata import entry_points

    return tuple(sorted({ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)}))


def _pick(found: dict[str, Any], name: str | None, where: str) -> Any:
    if name is not None:
        if name not in found:
            raise PlantError(
                f"{where} defines no PlantDefinition named {name!r}"
                + (f"; it defines: {', '.join(sorted(found))}" if found else "")
            )
        return found[name]
    distinct = {id(v): v for v in found.values()}
    if len(distinct) == 1:
        return next(iter(distinct.values()))
    if not found:
        raise PlantError(f"{where} defines no module-level PlantDefinition")
    raise PlantError(
        f"{where} defines several plant definitions ({', '.join(sorted(found))}); pick one "
        f"with {where}:NAME"
    )


def _load_file(route: str) -> Any:
    text, name = _split_file(route)
    path = Path(text).expanduser()
    if not path.is_file():
        raise PlantError(f"plant file {path.resolve()} does not exist")
    path = path.resolve()
    mod_name = "plantsim_plant_" + hashlib.sha256(str(path).encode()).hexdigest()[:16]
    module = sys.modules.get(mod_name)
    if module is None:
        spec = importlib.util.spec_from_file_location(mod_name, path)
        if spec is None or spec.loader is None:
            raise PlantError(f"plant file {path} cannot be loaded as a Python module")
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module  # its functions pickle by this name in this process
        try:
            spec.loader.exec_module(module)
        except PlantError:
            del sys.modules[mod_name]
            raise
        except Exception as e:
            del sys.modules[mod_name]
            raise PlantError(f"plant file {path} failed to load: {type(e).__name__}: {e}") from e
    return _pick(_definitions_in(module), name, str(path))


def _load_module(route: str) -> Any:
    mod, _, name = route.partition(":")
    try:
        module = importlib.import_module(mod)
    except ImportError as e:
        raise PlantError(f"plant {route!r}: module {mod!r} cannot be imported: {e}") from e
    return _pick(_definitions_in(module), name, mod)


def _load_entry_point(name: str) -> Any:
    from importlib.metadata import entry_points

    from plantsim.plants.base import PlantDefinition

    eps = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == name]
    if not eps:
        return None
    try:
        target = eps[0].load()
    except Exception as e:
        raise PlantError(
            f"entry point {name!r} ({eps[0].value}) of group {ENTRY_POINT_GROUP!r} failed to "
            f"load: {type(e).__name__}: {e}"
        ) from e
    if isinstance(target, ModuleType):
        target = _pick(_definitions_in(target), None, eps[0].value)
    if not isinstance(target, PlantDefinition):
        raise PlantError(
            f"entry point {name!r} ({eps[0].value}) is a {type(target).__name__}, not a "
            "PlantDefinition"
        )
    return target


def load_route(route: str) -> Any:
    """The definition ``route`` names (a file, ``module:NAME`` or an entry point), or None if it
    is none of these (an entry point of that name is not installed).

    Raises:
        PlantError: the file or module does not exist, fails to load, or does not define one
            plant definition (the message says which).
    """
    if is_file_route(route):
        return _load_file(route)
    if is_module_route(route):
        return _load_module(route)
    return _load_entry_point(route)


def source_file(defn: Any) -> Path | None:
    """The file that defines ``defn`` (where its ``rhs`` lives), or None if there is none."""
    module = sys.modules.get(getattr(defn.rhs, "__module__", "") or "")
    f = getattr(module, "__file__", None)
    return Path(f) if f and Path(f).is_file() else None
