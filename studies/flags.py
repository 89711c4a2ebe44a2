"""Command-line flags derived from a config dataclass: one flag per setting, its help the
setting's docstring.

Every setting of a study's config is already written once, as a dataclass field with a type and a
docstring (the attribute docstring under the field, or the ``Attributes:`` section of the class
docstring). :func:`add_config_flags` turns each field into a flag, so no flag or help line is
typed twice:

- a top-level field ``set_file`` becomes ``--set-file``, a field of a nested config
  ``ppo.learning_rate`` becomes ``--ppo.learning-rate`` (in an argument group named after the
  section, as ``tyro`` does);
- the value is parsed by the field's type: ``int``, ``float``, ``str``; ``bool`` gives
  ``--name`` / ``--no-name``; a ``tuple[T, ...]`` takes comma-separated values (``''`` is the
  empty tuple); ``T | None`` also takes ``none``; other types (mappings, tuples of tuples) are
  left to ``--config FILE``;
- a field whose ``metadata`` has ``"choices"`` lists them in its help (a ``str`` field's value
  is checked against them by the parser);
- no flag has a default (a flag not given is absent from the parsed namespace): it leaves the
  preset's (or ``--config`` file's) value, and :func:`overrides` returns only what was given,
  nested like the config's dict form, for :func:`plantsim.config.from_dict` to check (an
  out-of-range value is refused there, naming the field).

Example:
    >>> import argparse
    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Settings:
    ...     episodes: int = 10
    ...     checks: tuple[str, ...] = ("a",)
    ...     verbose: bool = False
    >>> p = argparse.ArgumentParser()
    >>> names = add_config_flags(p, Settings)
    >>> overrides(p.parse_args(["--episodes", "5", "--checks", "a,b", "--verbose"]), names)
    {'episodes': 5, 'checks': ['a', 'b'], 'verbose': True}
    >>> overrides(p.parse_args([]), names)
    {}
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import re
import textwrap
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = ["FlagNames", "add_config_flags", "field_docs", "overrides"]

FlagNames = dict[str, tuple[str, ...]]
"""``dest`` of each derived flag -> the path of its field in the config (``("ppo", "gamma")``)."""

_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")


def _plain(doc: str) -> str:
    """A docstring as one help paragraph: Sphinx roles and double backquotes dropped."""
    text = " ".join(doc.split())
    text = _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1], text)
    return text.replace("``", "").replace("%", "%%")


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Each field's documentation: the attribute docstring under it, else its entry in the
    class docstring's ``Attributes:`` section; fields without either are left out."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):  # a subclass's docs win
        if not dataclasses.is_dataclass(klass):
            continue
        docs.update(_attributes_section(klass.__doc__ or ""))
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0]
        if not isinstance(body, ast.ClassDef):
            continue
        stmts = body.body
        for stmt, nxt in zip(stmts, stmts[1:], strict=False):
            if (
                isinstance(stmt, ast.AnnAssign)
                and isinstance(stmt.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[stmt.target.id] = inspect.cleandoc(nxt.value.value)
    return docs


def _attributes_section(doc: str) -> dict[str, str]:
    """``name: text`` entries of a Google-style ``Attributes:`` section."""
    lines = inspect.cleandoc(doc).splitlines()
    out: dict[str, str] = {}
    inside, current = False, None
    for line in lines:
        if line.strip() == "Attributes:":
            inside = True
            continue
        if not inside:
            continue
        if line and not line.startswith(" "):  # the next section
            break
        m = re.match(r"^ {4}(\w+)(?: \([^)]*\))?: (.*)$", line)
        if m:
            current = m.group(1)
            out[current] = m.group(2)
        elif current and line.strip():
            out[current] += " " + line.strip()
    return out


def _parser_of(tp: Any) -> tuple[Any, str] | None:
    """``(parse(text), metavar)`` for a field type the command line can take, else None."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        inner = _parser_of(args[0]) if len(args) == 1 else None
        if inner is None:
            return None
        parse, metavar = inner

        def optional(text: str) -> Any:
            return None if text.strip().lower() == "none" else parse(text)

        return optional, f"{metavar}|none"
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) != 2 or args[1] is not Ellipsis:
            return None
        item = _parser_of(args[0])
        if item is None or typing.get_origin(args[0]) is not None:
            return None
        parse_item, metavar = item

        def many(text: str) -> list[Any]:
            parts = [p.strip() for p in text.split(",")]
            return [] if parts == [""] else [parse_item(p) for p in parts]

        return many, f"{metavar}[,{metavar}...]"
    if tp is int:
        return _number(int), "N"
    if tp is float:
        return _number(float), "X"
    if tp is str:
        return str, "TEXT"
    return None


def _number(kind: type) -> Any:
    def parse(text: str) -> Any:
        try:
            return kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None

    parse.__name__ = kind.__name__
    return parse


def add_config_flags(
    parser: argparse.ArgumentParser,
    cls: type,
    *,
    skip: Iterable[str] = (),
    help_suffix: Mapping[str, str] | None = None,
    title: str | None = None,
) -> FlagNames:
    """Add one flag per field of the config dataclass ``cls`` (nested configs recursively, in
    argument groups) to ``parser``; returns the flags' field paths for :func:`overrides`.

    Args:
        skip: top-level fields the command handles itself (e.g. ``preset``, ``plant``).
        help_suffix: text appended to a top-level field's help (e.g. the default a command
            line option moves with the plant).
        title: put the top-level flags in an argument group of this title.
    """
    names: FlagNames = {}
    group = parser.add_argument_group(title) if title else parser
    _add(parser, group, cls, (), set(skip), dict(help_suffix or {}), names)
    return names


def _add(
    parser: argparse.ArgumentParser,
    group: Any,
    cls: type,
    path: tuple[str, ...],
    skip: set[str],
    suffix: dict[str, str],
    names: FlagNames,
) -> None:
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    nested: list[tuple[dataclasses.Field[Any], type]] = []
    for f in dataclasses.fields(cls):
        if not path and f.name in skip:
            continue
        tp = hints[f.name]
        sub = _dataclass_of(tp)
        if sub is not None:
            nested.append((f, sub))
            continue
        flag = "--" + ".".join((*path, f.name)).replace("_", "-")
        dest = "cfg__" + "__".join((*path, f.name))
        doc = _plain(docs.get(f.name, "")) or f.name.replace("_", " ")
        if not path and f.name in suffix:
            doc = f"{doc} {suffix[f.name]}"
        choices = f.metadata.get("choices")
        if choices:
            doc = f"{doc} One of: {', '.join(map(str, choices))}."
        if tp is bool:
            group.add_argument(
                flag, dest=dest, action=argparse.BooleanOptionalAction,
                default=argparse.SUPPRESS, help=doc,
            )  # fmt: skip
        else:
            parsed = _parser_of(tp)
            if parsed is None:
                continue  # a mapping or a table: --config FILE takes it
            parse, metavar = parsed
            if choices and tp is str:
                metavar = "{" + ",".join(choices) + "}"
            group.add_argument(
                flag, dest=dest, type=parse, metavar=metavar, default=argparse.SUPPRESS,
                choices=choices if tp is str else None, help=doc,
            )  # fmt: skip
        names[dest] = (*path, f.name)
    for f, sub in nested:
        title = ".".join((*path, f.name))
        doc = _plain(docs.get(f.name, ""))
        _add(parser, parser.add_argument_group(title, doc or None), sub, (*path, f.name), skip,
             suffix, names)  # fmt: skip


def _dataclass_of(tp: Any) -> type | None:
    """The dataclass ``tp`` is (or ``T | None`` wraps), else None."""
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        tp = args[0] if len(args) == 1 else None
    return tp if isinstance(tp, type) and dataclasses.is_dataclass(tp) else None


def overrides(args: argparse.Namespace, names: FlagNames) -> dict[str, Any]:
    """The values of the derived flags that were given, nested like the config's dict form."""
    out: dict[str, Any] = {}
    for dest, path in names.items():
        if not hasattr(args, dest):
            continue
        value = getattr(args, dest)
        node = out
        for key in path[:-1]:
            node = node.setdefault(key, {})
        node[path[-1]] = value
    return out
