"""Frozen-dataclass configurations: strict construction from dicts and JSON-ready dumps.

Every component keeps its settings in a frozen dataclass next to it. ``from_dict`` is the one way
user data (presets, JSON files, CLI overrides) becomes such a config: an unknown key is an error
that names it and lists the valid ones, nested dataclass fields are built recursively, every
``float`` field is finite and every seed within :data:`MAX_SEED`.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any, TypeVar

from plantsim.errors import ConfigError

__all__ = ["ConfigError", "from_dict", "to_dict", "replace_checked"]

T = TypeVar("T")

MAX_SEED = 2**31 - 1
"""The largest seed a config takes (any field named ``seed`` or ``*_seed``): numpy's legacy
seeding, which stable-baselines3 uses, takes ``< 2**32``; the margin leaves room for the run
offsets ``seed + run``."""


def to_dict(cfg: Any) -> Any:
    """A JSON-ready copy of a (nested) dataclass config: tuples become lists."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, dict):
        return {k: to_dict(v) for k, v in cfg.items()}
    return cfg


def _short(value: Any) -> str:
    """``repr(value)``, an integer of more than 20 digits as ``~1.2e+21``."""
    if isinstance(value, int) and abs(value) >= 10**20:
        return (
            f"~{float(value):.3g}"
            if abs(value) < 10**308
            else f"an integer of {len(str(abs(value)))} digits"
        )
    return repr(value)


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{where} must be a mapping for {tp.__name__}, got {value!r}")
        return from_dict(tp, value, where=where)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{where} must have {len(args)} entries, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in pairs)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, where)
            except ConfigError:
                continue
        raise ConfigError(f"{where} = {value!r} does not fit {tp}")
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        try:
            x = float(value)
        except OverflowError:  # an int beyond float's range
            x = math.inf
        if not math.isfinite(x):
            raise ConfigError(f"{where} must be a finite number, got {_short(value)}")
        return x
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        if where.rsplit(".", 1)[-1].endswith("seed") and not 0 <= value <= MAX_SEED:
            raise ConfigError(
                f"{where} must be a seed in 0 .. {MAX_SEED:,} (what numpy, torch and "
                f"stable-baselines3 all take, with room for run offsets), got {_short(value)}"
            )
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        return value
    return value


def from_dict(cls: type[T], data: dict[str, Any], where: str | None = None) -> T:
    """Build the dataclass ``cls`` from ``data``; unknown keys raise :class:`ConfigError`.

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass(frozen=True)
        ... class C:
        ...     steps: int = 10
        >>> from_dict(C, {"steps": 5})
        C(steps=5)
        >>> from_dict(C, {"stpes": 5})
        Traceback (most recent call last):
        ...
        plantsim.errors.ConfigError: unknown setting 'stpes' for C; valid settings: steps
    """
    where = where or cls.__name__
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ConfigError(
            f"unknown setting {unknown[0]!r} for {where}; valid settings: {', '.join(fields)}"
        )
    kwargs = {k: _convert(hints[k], v, f"{where}.{k}") for k, v in data.items()}
    return cls(**kwargs)


def replace_checked(cfg: T, **changes: Any) -> T:
    """``dataclasses.replace`` that rejects unknown keys with the list of valid ones."""
    merged = {**to_dict(cfg), **changes}
    return from_dict(type(cfg), merged)
