"""YAML -> frozen, validated dataclasses: the one loader every file of the project goes through.

YAML files -> frozen, validated dataclasses; one clear error per bad field.

Every schema is a frozen dataclass. ``load(cls, path)`` reads with `YamlLoader` (PyYAML's
SafeLoader: no tags that build objects; floats as YAML 1.2 writes them), then ``from_mapping``
walks the dataclass fields: unknown keys, missing fields, wrong types and out-of-range values
each raise ``ConfigError`` whose text is one line, ``FILE: FIELD: PROBLEM``. Range rules sit
on the fields as metadata (``gt``, ``ge``, ``le``, ``choices``), so the schema reads as the
documentation of the file.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import types
import typing
from dataclasses import field
from enum import IntEnum
from pathlib import Path
from typing import Any, Literal

import yaml


class ConfigError(ValueError):
    """A bad config or scenario file; ``str()`` is one line naming file, field and problem."""


def rule(default: Any = dataclasses.MISSING, **checks: Any) -> Any:
    """A dataclass field with range checks (gt, ge, lt, le, min_len, max_len); ``why``: the
    reason for a bound, added to its message (a limit the user did not choose, e.g. a
    standard's)."""
    kwargs: dict[str, Any] = {"metadata": checks}
    if isinstance(default, list | dict):
        kwargs["default_factory"] = lambda d=default: type(d)(d)
    elif default is not dataclasses.MISSING:
        kwargs["default"] = default
    return field(**kwargs)


MAX_DEPTH = 12
_NONE = type(None)


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " or ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is tuple:
        return f"list of {_type_name(typing.get_args(tp)[0])}"
    if tp is _NONE:
        return "null"
    if dataclasses.is_dataclass(tp):
        return "mapping"
    return getattr(tp, "__name__", str(tp))


def _convert(tp: Any, value: Any, where: str, depth: int) -> Any:
    if depth > MAX_DEPTH:
        raise ConfigError(f"{where}: nested too deeply")
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(tp)
        if value is None and _NONE in options:
            return None
        # A mapping can only be a dataclass option, a list only a list option: when the shape
        # leaves one, its own error (naming the inner field) is the useful one, not "expected
        # A or B".
        if isinstance(value, dict | list):
            shaped = [o for o in options if _takes_shape(o, value)]
            if len(shaped) == 1:
                return _convert(shaped[0], value, where, depth + 1)
        errors = []
        for option in options:
            if option is _NONE:
                continue
            try:
                return _convert(option, value, where, depth + 1)
            except ConfigError as exc:
                errors.append(exc)
        if len(errors) == 1:
            raise errors[0]
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {describe(value)}")
    if origin is Literal:
        if value in typing.get_args(tp) and type(value) is type(typing.get_args(tp)[0]):
            return value
        raise ConfigError(f"{where}: expected one of {_type_name(tp)}, got {value!r}")
    if origin is tuple:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {describe(value)}")
        (item_tp, _) = typing.get_args(tp)
        return tuple(_convert(item_tp, v, f"{where}[{i}]", depth + 1) for i, v in enumerate(value))
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, where, depth + 1)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {describe(value)}")
        out = float(value)
        if not math.isfinite(out):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return out
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {describe(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {describe(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {describe(value)}")
        return value
    raise TypeError(f"schema type {tp!r} not supported")  # a bug in a schema, not in a file


def _takes_shape(tp: Any, value: dict | list) -> bool:
    if isinstance(value, dict):
        return dataclasses.is_dataclass(tp)
    return typing.get_origin(tp) is tuple


def describe(value: Any) -> str:
    """A value as error messages name it (kind and a short repr)."""
    if value is None:
        return "null"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    text = repr(value)
    return f"{type(value).__name__} {text[:40]}"


def _check_range(value: Any, checks: dict[str, Any], where: str) -> None:
    if value is None:
        return
    items = value if isinstance(value, tuple) else (value,)
    why = f" ({checks['why']})" if "why" in checks else ""
    for v in items:
        if not isinstance(v, int | float) or isinstance(v, bool):
            continue
        if "gt" in checks and not v > checks["gt"]:
            raise ConfigError(f"{where}: must be > {checks['gt']}, got {v!r}{why}")
        if "ge" in checks and not v >= checks["ge"]:
            raise ConfigError(f"{where}: must be >= {checks['ge']}, got {v!r}{why}")
        if "lt" in checks and not v < checks["lt"]:
            raise ConfigError(f"{where}: must be < {checks['lt']}, got {v!r}{why}")
        if "le" in checks and not v <= checks["le"]:
            raise ConfigError(f"{where}: must be <= {checks['le']}, got {v!r}{why}")
    if isinstance(value, tuple):
        if "min_len" in checks and len(value) < checks["min_len"]:
            raise ConfigError(f"{where}: needs at least {checks['min_len']} entries")
        if "max_len" in checks and len(value) > checks["max_len"]:
            raise ConfigError(f"{where}: allows at most {checks['max_len']} entries")


def part(name: str) -> Any:
    """A field that belongs to part ``name`` of a file: required where that part is read.

    A file may leave out a part its reader does not use (the emulator reads no controller);
    a reader that asks for the part gets "missing field", and null is refused as for any
    mapping, so a file read for every part behaves as if the field had no default.
    """
    return field(default=None, metadata={"part": name})


def _without_none(tp: Any) -> Any:
    options = tuple(o for o in typing.get_args(tp) if o is not _NONE)
    return options[0] if len(options) == 1 else typing.Union[options]  # noqa: UP007


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    # resolved once per class: a sweep builds thousands of scenarios (issue 17)
    return typing.get_type_hints(cls)


def from_mapping(
    cls: type,
    data: Any,
    where: str = "",
    depth: int = 0,
    parts: tuple[str, ...] | None = None,
) -> Any:
    """Build dataclass ``cls`` from a YAML mapping, checking every field.

    ``parts`` names the parts (fields made with ``part``) the reader needs; None = all of them.
    """
    label = where or "(top level)"
    if not isinstance(data, dict):
        raise ConfigError(f"{label}: expected a mapping, got {describe(data)}")
    hints = _type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{_join(where, str(key))}: unknown key (known: {known})")
    values = {}
    for name, f in fields.items():
        sub = _join(where, name)
        part_name = f.metadata.get("part")
        needed = part_name is not None and (parts is None or part_name in parts)
        if name not in data:
            optional = f.default is not dataclasses.MISSING
            optional = optional or f.default_factory is not dataclasses.MISSING
            if needed or not optional:
                raise ConfigError(f"{sub}: missing field")
            continue
        tp = _without_none(hints[name]) if needed else hints[name]
        value = _convert(tp, data[name], sub, depth + 1)
        _check_range(value, dict(f.metadata), sub)
        values[name] = value
    obj = cls(**values)
    check = getattr(obj, "check", None)
    if check is not None:
        problem = check()
        if problem:
            field_name, text = problem
            raise ConfigError(f"{_join(where, field_name)}: {text}")
    return obj


def _join(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


class YamlLoader(yaml.SafeLoader):
    """safe_load's loader with YAML 1.2's floats: ``1e-9``, ``1E3`` and ``-2.5e-3`` are
    numbers (YAML 1.1, which PyYAML follows, needs a dot and a signed exponent, and reads
    them as strings). Everything else is SafeLoader's."""


_FLOAT_TAG = "tag:yaml.org,2002:float"
YamlLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != _FLOAT_TAG]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
YamlLoader.add_implicit_resolver(
    _FLOAT_TAG,
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str) -> Any:
    """YAML text as `load` reads it (`YamlLoader`); raises yaml.YAMLError."""
    return yaml.load(text, Loader=YamlLoader)  # noqa: S506 - a SafeLoader subclass


def read_yaml(path: str | Path) -> Any:
    """The data of a UTF-8 YAML file (`YamlLoader`); every problem, an unreadable, binary or
    non-UTF-8 file too, is one ConfigError line naming the file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not a UTF-8 text file (byte {raw[exc.start]:#04x} at offset {exc.start})"
        ) from None
    try:
        data = parse_yaml(text)
    except yaml.reader.ReaderError as exc:  # a control character: a binary file, most likely
        char = exc.character if isinstance(exc.character, int) else ord(exc.character)
        raise ConfigError(
            f"{path}: not a YAML text file (control character U+{char:04X} at offset "
            f"{exc.position})"
        ) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or type(exc).__name__
        raise ConfigError(f"{path}: not valid YAML{at}: {problem}") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply") from None
    return data


def load(cls: type, path: str | Path, parts: tuple[str, ...] | None = None) -> Any:
    """Read ``path`` (`read_yaml`) and validate it as ``cls``, one ConfigError line naming
    the file for every problem."""
    data = read_yaml(path)
    try:
        return from_mapping(cls, data, parts=parts)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply") from None


# -- shared by every room (config is the leaf each of them may import) ----------------------


def to_plain(obj: Any) -> Any:
    """``dataclasses.asdict`` output with tuples as lists, so ``yaml.safe_dump`` writes it
    as plain YAML that ``load`` reads back (a tuple would need a Python tag)."""
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    return obj


class ExitCode(IntEnum):
    """Process exit codes of every command (DESIGN.md, command line)."""

    OK = 0  # done
    FAULT = 1  # runtime fault (drive or bus); for replay: the commands differ
    USAGE = 2  # bad usage or config: one line naming file, field and problem
