"""The controller an online study puts under the Safety Supervisor, chosen by name.

An online study's ``controller`` setting names what proposes the inputs Algorithm 2 checks
(:data:`CONTROLLER_CHOICES`):

* ``"agent"``: the saved agent of the study's ``agent`` folder (the default; it learns online);
* ``"mpc"``: the economic MPC of :mod:`controllers.mpc` on the plant's controller model
  (:func:`controllers.plant_models.controller_model`), with the set's polytope as state and
  terminal constraint, the set's certified backup table as its last fallback and the plant's
  economic stage cost as objective (the paper's ``l_e`` for the paper's CSTR), horizon
  :data:`MPC_HORIZON`; a plant without an economic cost is refused;
* ``"lqr"``: the saturated LQR of :func:`controllers.plant_models.backup_lqr` (the supervisor's
  backup controller) as the proposer;
* ``"module:attr"`` or ``"path/to/file.py:attr"``: a user's controller. ``attr`` is called with
  the resolved plant, ``factory(plant: ResolvedPlant) -> Controller`` (a class whose constructor
  takes the plant works the same way); what it returns must have ``act(x) -> u`` (shape
  ``(n_u,)`` in U), and may have ``act_batch(x) -> u`` ``(n, n_u)`` and ``reset()`` (called
  before every online episode).

A controller learns online when it has ``sample`` and ``online_update``
(:class:`~controllers.supervisor.OnlineAgent`, :func:`learns`); one that does not runs with
retraining off (:func:`supervisor_settings`: ``max_itr = 0``, the supervisor goes from a rejected
proposal straight to the backup). Only saved agents are saved with the online run's chunks, so a
controller given by name that learns is not resumed (its run starts over).

Light to import (numpy and the config helpers): the MPC, the LQR and a user's module are imported
when a controller is made.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import re
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from plantsim.config import ConfigError

if TYPE_CHECKING:
    from controllers.supervisor import SupervisorConfig
    from plantsim.plant_config import ResolvedPlant

__all__ = [
    "CONTROLLER_CHOICES",
    "MPC_HORIZON",
    "batch_policy",
    "check_controller",
    "controller_identity",
    "controller_label",
    "learns",
    "make_controller",
    "supervisor_settings",
]

CONTROLLER_CHOICES = ("agent", "mpc", "lqr")
"""The controllers by name; besides them, ``module:attr`` (module docstring)."""
MPC_HORIZON = 10
"""Horizon of the ``"mpc"`` controller (the objectives study's MPC default)."""
_USER = re.compile(r"^(?P<module>[A-Za-z_][\w.]*|.+\.py):(?P<attr>[A-Za-z_]\w*)$")
_CHOICES_TEXT = (
    "choose one of: agent, mpc, lqr, or module:attr (a factory(plant: ResolvedPlant) -> "
    "Controller in an importable module or a .py file)"
)


def check_controller(name: str, owner: str) -> None:
    """Refuse a ``controller`` setting that is neither a name of :data:`CONTROLLER_CHOICES` nor of
    the form ``module:attr`` (``owner`` names the setting in the message).

    Raises:
        ConfigError: one line listing the choices.

    Example:
        >>> check_controller("lqr", "Cfg.controller")
        >>> check_controller("pid", "Cfg.controller")
        Traceback (most recent call last):
        ...
        plantsim.errors.ConfigError: Cfg.controller = 'pid' is not valid; choose one of: agent, mpc, lqr, or module:attr (a factory(plant: ResolvedPlant) -> Controller in an importable module or a .py file)
    """  # noqa: E501
    if name in CONTROLLER_CHOICES or (isinstance(name, str) and _USER.match(name)):
        return
    raise ConfigError(f"{owner} = {name!r} is not valid; {_CHOICES_TEXT}")


def controller_label(name: str) -> str | None:
    """The results sub-folder of a controller: None for ``"agent"`` (the study's own folder),
    the name for the others, ``module.attr`` (file stem for a ``.py`` path) for a user's.

    Example:
        >>> controller_label("agent"), controller_label("mpc"), controller_label("a/my_pid.py:PID")
        (None, 'mpc', 'my_pid.PID')
    """
    if name == "agent":
        return None
    m = _USER.match(name)
    if m is None:
        return name
    module = m["module"]
    if module.endswith(".py"):
        module = Path(module).stem
    return f"{module}.{m['attr']}"


def controller_identity(name: str) -> dict[str, Any]:
    """The controller's part of an online run's resume key: its name, and for a user's controller
    the SHA-256 of its source file (an edited controller is run again, never resumed)."""
    m = _USER.match(name)
    if m is None or name in CONTROLLER_CHOICES:
        return {"controller": name}
    path = _module_file(m["module"])
    digest = hashlib.sha256(path.read_bytes()).hexdigest() if path is not None else None
    return {"controller": name, "source_sha256": digest}


def _module_file(module: str) -> Path | None:
    if module.endswith(".py"):
        return Path(module)
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    return Path(spec.origin) if spec is not None and spec.origin else None


def learns(controller: Any) -> bool:
    """Whether ``controller`` can be updated online (has ``sample`` and ``online_update``)."""
    return callable(getattr(controller, "online_update", None)) and callable(
        getattr(controller, "sample", None)
    )


def supervisor_settings(config: SupervisorConfig, learning: bool) -> SupervisorConfig:
    """``config`` for a controller that learns; with ``max_itr = 0`` (no retraining: a rejected
    proposal goes straight to the backup) for one that does not."""
    return config if learning else replace(config, max_itr=0)


def batch_policy(controller: Any) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """``x (n, n_x) -> u (n, n_u)``: the controller's ``act_batch`` if it has one, else its
    ``act`` row by row."""
    fn = getattr(controller, "act_batch", None)
    if callable(fn):
        return fn

    def rows(x: NDArray[np.float64]) -> NDArray[np.float64]:
        xa = np.asarray(x, dtype=np.float64)
        return np.stack([np.asarray(controller.act(xi), dtype=np.float64) for xi in xa])

    return rows


def make_controller(name: str, plant: ResolvedPlant, cis: Any) -> Any:
    """The controller ``name`` (not ``"agent"``: a saved agent is loaded by the study) for
    ``plant`` on the certified set ``cis`` (its polytope and backup table).

    Raises:
        ConfigError: ``"mpc"`` for a plant without an economic stage cost; a user's module or
            attribute that cannot be found, or a factory whose result has no ``act``.
    """
    from controllers.plant_models import backup_lqr, controller_model

    if name == "lqr":
        return backup_lqr(plant)
    if name == "mpc":
        if plant.definition.economic is None:
            raise ConfigError(
                f"controller 'mpc' maximises the plant's economic stage cost, and plant "
                f"{plant.name!r} has none (PlantDefinition.economic is None); give the definition "
                "economic=EconomicCost(fn=...) or choose another controller"
            )
        from controllers.mpc import EconomicMPC, MPCConfig
        from plantsim.rewards import make_objective

        # the paper's l_e for the paper's CSTR; any other plant's its own (as the objectives study)
        objective = (
            None if plant.config.is_default else make_objective("economic", plant=plant.definition)
        )
        return EconomicMPC(
            controller_model(plant), cis.polytope, MPCConfig(horizon=MPC_HORIZON), backup=cis,
            objective=objective,
        )  # fmt: skip
    m = _USER.match(name)
    if m is None:
        raise ConfigError(f"controller = {name!r} is not valid; {_CHOICES_TEXT}")
    factory = getattr(_import(m["module"], name), m["attr"], None)
    if not callable(factory):
        raise ConfigError(
            f"controller {name!r}: {m['module']} has no callable {m['attr']!r} "
            "(a factory(plant: ResolvedPlant) -> Controller)"
        )
    controller = factory(plant)
    if not callable(getattr(controller, "act", None)):
        raise ConfigError(
            f"controller {name!r}: {m['attr']}(plant) returned {type(controller).__name__}, "
            "which has no act(x) -> u"
        )
    return controller


def _import(module: str, name: str) -> Any:
    """The user's module: imported by name, or loaded from a ``.py`` file."""
    if not module.endswith(".py"):
        try:
            return importlib.import_module(module)
        except ImportError as e:
            raise ConfigError(f"controller {name!r}: cannot import {module!r} ({e})") from e
    path = Path(module)
    if not path.is_file():
        raise ConfigError(f"controller {name!r}: no file {path.resolve()}")
    mod_name = (
        f"_plantsim_controller_{hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]}"
    )
    spec = importlib.util.spec_from_file_location(mod_name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = mod
    spec.loader.exec_module(mod)
    return mod
