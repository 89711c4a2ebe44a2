"""Plumbing every study and command shares: presets, ``--config``, the plant options.

``load_preset(cls, folder, preset)`` reads ``studies/presets/<folder>/<preset>.json`` strictly;
``--config FILE`` (:func:`add_config_arg`, :func:`base_config`) starts a command from the
``config.json`` (or the ``config`` of a ``results.json``) an earlier run wrote instead of a
preset, so any run can be repeated exactly; the other options still override it.

``--plant NAME`` picks a registered plant (``plantsim.plants.available_plants()``) or names one of
your own by a route (:mod:`plantsim.plants.routes`: ``path/to/my_plant.py``,
``package.module:NAME``, an installed ``plantsim.plants`` entry point; the config records the
route, so worker processes load the same plant), ``--fmu PATH`` the FMU that plays it (default:
the plant's own, generated from its definition on demand), ``--param NAME=VALUE`` (repeatable)
overrides a parameter in the FMU and in the model alike, ``--binding FILE`` maps the plant's names
onto a foreign FMU (:mod:`plantsim.binding`). Together they make the
:class:`~plantsim.plant_config.PlantConfig` a command records in its ``config.json``.

The rest is what the studies share beyond the options: the config checks every study makes
(:func:`check_study_basics`, :func:`check_episode_steps`), the sweep options
(:func:`add_backend_arguments`) and the sample standard deviation of the runs
(:func:`sample_std`). This module is imported by ``plantsim --help``, so everything heavy is
imported where it is used.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from plantsim.config import ConfigError, from_dict, to_dict
from plantsim.plant_config import PlantConfig

if TYPE_CHECKING:
    pass

__all__ = [
    "PRESETS",
    "add_backend_arguments",
    "add_config_arg",
    "add_plant_args",
    "base_config",
    "check_episode_steps",
    "check_preset",
    "check_study_basics",
    "config_from_file",
    "sample_std",
    "load_preset",
    "merged",
    "parse_param",
    "plant_changes",
    "plant_from_args",
]


def parse_param(text: str) -> tuple[str, float]:
    """``"UA=40000"`` → ``("UA", 40000.0)``; a clear argparse error otherwise."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE (e.g. UA=40000), got {text!r}")
    try:
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{name}: {value!r} is not a number (expected NAME=VALUE, e.g. UA=40000)"
        ) from None


def add_plant_args(parser: argparse.ArgumentParser) -> None:
    """Add ``--plant``, ``--fmu`` and ``--param`` to a sub-command's parser."""
    g = parser.add_argument_group("plant")
    g.add_argument(
        "--plant",
        help="registered plant name (default: the config's, cstr), or a plant of your own: "
        "path/to/my_plant.py, package.module:NAME or an installed 'plantsim.plants' entry point",
    )
    g.add_argument("--fmu", help="FMU file that plays the plant (default: the plant's build)")
    g.add_argument(
        "--binding",
        metavar="FILE",
        help="binding JSON that maps the plant's names onto a foreign FMU (plantsim.binding)",
    )
    g.add_argument(
        "--param",
        action="append",
        type=parse_param,
        default=None,
        metavar="NAME=VALUE",
        help="override a plant parameter in the FMU and the model (repeatable)",
    )


def plant_from_args(args: argparse.Namespace, base: PlantConfig | None = None) -> PlantConfig:
    """``base`` (the config's plant) with the command line's plant options applied.

    Naming another plant with ``--plant`` starts from that plant's defaults (its own FMU, no
    overrides), then applies ``--fmu``, ``--binding`` and ``--param``.
    """
    cfg = base or PlantConfig()
    name = getattr(args, "plant", None)
    if name and name != cfg.name:
        cfg = PlantConfig(name=name)
    changes: dict[str, Any] = {}
    fmu = getattr(args, "fmu", None)
    if fmu:
        changes["fmu"] = fmu
    binding = getattr(args, "binding", None)
    if binding:
        changes["binding"] = binding
    params = getattr(args, "param", None)
    if params:
        changes["parameters"] = {**cfg.parameters, **dict(params)}
    return replace(cfg, **changes) if changes else cfg


def config_from_file(
    cls: type,
    path: str,
    study_folder: str | Path | Mapping[str, Any] | None = None,
    preset: str = "quick",
) -> Any:
    """The config ``cls`` stored in ``path``, strictly: a ``config.json`` a command wrote, or a
    ``results.json`` (its ``config`` entry).

    With ``study_folder``, a file that leaves settings out (``{}``, or a few fields written by
    hand) gets them from a preset, as the command line would: the preset the file names, else
    ``preset`` (the command's ``--preset``, quick by default) — never the dataclass defaults,
    which are the ``default`` preset's sizes. Nested settings merge key by key.

    A relative path is taken from the current folder; a missing file's error names the absolute
    path tried.
    """
    import json

    p = Path(path).expanduser().resolve()
    if not p.is_file():
        raise ConfigError(f"config file {p} does not exist")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ConfigError(f"config file {p} is not valid JSON: {e}") from e
    if isinstance(data, dict) and "study" in data and isinstance(data.get("config"), dict):
        data = data["config"]  # a results.json
    if study_folder is not None and isinstance(data, dict):
        named = data.get("preset")
        base = named if isinstance(named, str) and named in PRESETS else preset
        text = _preset_text(study_folder, base)
        data = merged(json.loads(text), data)
    return from_dict(cls, data, where=f"{p.name}")


def merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``, nested mappings key by key."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _preset_text(study_folder: str | Path | Mapping[str, Any], preset: str) -> str:
    """The text of a preset: ``<study_folder>/<preset>.json`` for a folder path, the entry
    ``preset`` of a mapping of presets, else ``studies/presets/<study_folder>/<preset>.json``."""
    check_preset(preset)
    if isinstance(study_folder, Mapping):
        import json

        if preset not in study_folder:
            raise ConfigError(f"no preset {preset!r}; this study has: {', '.join(study_folder)}")
        return json.dumps(study_folder[preset])
    if isinstance(study_folder, Path):
        return (study_folder / f"{preset}.json").read_text(encoding="utf-8")
    from importlib import resources

    return (
        resources.files("studies")
        .joinpath("presets", study_folder, f"{preset}.json")
        .read_text(encoding="utf-8")
    )


PRESETS = ("quick", "default", "paper")
"""The presets every study and command has (``studies/presets/<study>/<preset>.json``)."""


def check_preset(preset: str, *, custom: bool = False) -> None:
    """That ``preset`` is one of :data:`PRESETS` (with ``custom``: or a name starting with
    ``custom``, as a config that is no preset may be named).

    Raises:
        ConfigError: it is not (a ``ValueError``, too); the message lists the presets.
    """
    if preset in PRESETS or (custom and preset.startswith("custom")):
        return
    if custom:
        raise ConfigError(
            f"preset {preset!r} is not valid; choose one of: {', '.join(PRESETS)} "
            "(or a name starting with 'custom')"
        )
    raise ConfigError(f"unknown preset {preset!r}; choose one of: {', '.join(PRESETS)}")


def load_preset(cls: type, study_folder: str | Path | Mapping[str, Any], preset: str) -> Any:
    """The config ``cls`` from ``studies/presets/<study_folder>/<preset>.json`` (or from
    ``<study_folder>/<preset>.json`` when ``study_folder`` is a :class:`~pathlib.Path`, or the
    entry ``preset`` of a mapping); a preset that does not name itself gets its name as the
    config's ``preset``."""
    import dataclasses
    import json

    data = json.loads(_preset_text(study_folder, preset))
    if isinstance(data, dict) and any(f.name == "preset" for f in dataclasses.fields(cls)):
        data.setdefault("preset", preset)
    return from_dict(cls, data)


def add_config_arg(parser: argparse.ArgumentParser) -> None:
    """``--config FILE``: start from a config an earlier run wrote instead of ``--preset``."""
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="rerun from the config.json (or results.json) a run wrote; other options override it",
    )


def base_config(
    cls: type, study_folder: str | Path | Mapping[str, Any], args: argparse.Namespace
) -> Any:
    """The config a command starts from: ``--config FILE`` if given, else its ``--preset``."""
    path = getattr(args, "config", None)
    if path:
        return config_from_file(cls, path, study_folder, getattr(args, "preset", None) or "quick")
    return load_preset(cls, study_folder, args.preset)


def plant_changes(
    args: argparse.Namespace, cfg: Any, given: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The config changes (``from_dict`` form) the plant options of ``args`` make to ``cfg``.

    For a plant other than the paper's CSTR the defaults move with it: results go under
    ``results/plants/<label>/`` and each set file (a ``*_file`` setting) is that folder's
    ``sets/<same name>`` — unless ``given`` (the settings given on the command line) names
    them — so another plant never reads or overwrites the CSTR's.
    """
    given = given or {}
    plant = plant_from_args(args, cfg.plant)
    if plant == cfg.plant:
        return {}
    changes: dict[str, Any] = {"plant": to_dict(plant)}
    if not plant.is_default:
        root = plant.results_root()
        if "out" not in given and hasattr(cfg, "out"):
            changes["out"] = str(root)
        for name, value in to_dict(cfg).items():
            if name.endswith("_file") and isinstance(value, str) and value and name not in given:
                changes[name] = str(root / "sets" / Path(value).name)
    return changes


# -- the checks every study config makes ----------------------------------------------------------
def check_study_basics(preset: str, runs: int, seed: int, workers: int) -> None:
    """The checks every study config shares: a known preset, sensible run counts.

    Raises:
        ConfigError: ``preset`` is neither one of :data:`PRESETS` nor starts with ``custom``, or
            ``runs < 1``, ``seed < 0`` or ``workers < 0``.
    """
    check_preset(preset, custom=True)
    if runs < 1 or seed < 0 or workers < 0:
        raise ConfigError(f"need runs >= 1, seed >= 0, workers >= 0; got {runs}, {seed}, {workers}")


def check_episode_steps(**parts: Any) -> None:
    """That the parts of a config agree on the steps per episode.

    Each keyword is a part's name in the message and either a number of steps or a config with
    an ``episode_steps`` field, e.g. ``check_episode_steps(ppo=cfg.ppo, env=cfg.env,
    evaluation=cfg.evaluation)`` or ``check_episode_steps(study=cfg.episode_steps, ...)``.

    Raises:
        ConfigError: they differ (the message lists every part's value, in the order given).
    """
    steps = {name: getattr(v, "episode_steps", v) for name, v in parts.items()}
    if len(set(steps.values())) > 1:
        listed = ", ".join(f"{name} {n}" for name, n in steps.items())
        raise ConfigError(f"episode_steps must agree: {listed}")


# -- the sweep options ------------------------------------------------------------------------
def add_backend_arguments(p: argparse.ArgumentParser) -> None:
    """``--backend`` and ``--ray-address``: where a study's sweep runs."""
    from plantsim.sweep import BACKENDS

    p.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="local: one process per core (default); ray: Ray tasks (pip install 'plantsim[ray]')",
    )
    p.add_argument(
        "--ray-address",
        help="join this Ray cluster (ray.init(address=...), e.g. auto); default: a local instance",
    )


def sample_std(values: Any, axis: int | None = None) -> Any:
    """The sample standard deviation (``ddof = 1``, the estimate of the spread of the runs'
    population, which the report's ± and its intervals need) of ``values``; 0 for one value."""

    a = np.asarray(values, dtype=np.float64)
    n = a.size if axis is None else a.shape[axis]
    return np.zeros_like(a.mean(axis=axis)) if n < 2 else a.std(axis=axis, ddof=1)
