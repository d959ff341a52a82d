"""Typed TOML configuration: turn TOML tables into frozen dataclasses, or say exactly why not.

Every configuration file of tcpf (scenarios, planner specs) is described by frozen dataclasses
whose fields carry type hints and an attribute docstring (the string literal right after the
field). :func:`parse` walks a TOML table against such a dataclass:

* unknown keys are rejected (with the list of keys that are allowed);
* missing required keys are reported;
* values are checked against the type hint (``float``, ``int``, ``bool``, ``str``,
  :class:`fractions.Fraction`, ``Literal[...]``, ``tuple[X, ...]``, fixed-length tuples,
  ``dict[str, X]``, nested dataclasses and ``X | None``);
* a dataclass may validate itself in ``__post_init__`` by raising :class:`FieldError`, which
  names the offending field.

Errors are :class:`ConfigError` and name the file, the dotted key and what was expected, e.g.
``scenarios/x.toml: network.slots[2].duration_s: must be > 0 s (got -0.03)``.

Decimal numbers are read exactly (``tomllib`` with ``parse_float=Decimal``): a field typed
:class:`~fractions.Fraction` receives the number as written (``0.03`` is exactly 3/100), which
is what lets the topology tools decide equalities such as "edge integral = δ" exactly.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import itertools
import textwrap
import tomllib
import types
import typing
from decimal import Decimal
from fractions import Fraction
from functools import cache
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

__all__ = [
    "ConfigError",
    "FieldError",
    "field_docs",
    "load_toml",
    "parse",
    "schema_markdown",
    "to_toml",
]

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file could not be used.

    Parameters
    ----------
    source
        The file (or other origin) of the configuration.
    key
        Dotted key of the offending value, ``None`` for file-level problems.
    problem
        What is wrong and what was expected.
    """

    def __init__(self, source: str, key: str | None, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {problem}")


class FieldError(ValueError):
    """Raised by a dataclass ``__post_init__`` to reject the value of one of its fields.

    ``field`` may be a dotted sub-path (``"slots[1].edges"``) relative to the dataclass.
    """

    def __init__(self, field: str, problem: str) -> None:
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}")


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file with exact decimals, raising :class:`ConfigError` on any failure."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(p), None, f"cannot read file ({exc.strerror or exc})") from exc
    return loads_toml(text, str(p))


def loads_toml(text: str, source: str) -> dict[str, Any]:
    """Parse TOML text with exact decimals, raising :class:`ConfigError` on syntax errors."""
    try:
        return tomllib.loads(text, parse_float=Decimal)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, None, f"not valid TOML ({exc})") from exc


def parse(cls: type[T], table: Any, source: str, key: str = "") -> T:
    """Build dataclass ``cls`` from a TOML ``table``.

    Parameters
    ----------
    cls
        A frozen dataclass type.
    table
        The TOML table (a ``dict``) for it.
    source
        File name used in error messages.
    key
        Dotted key of ``table`` in the file (empty for the top level).

    Raises
    ------
    ConfigError
        Naming file, key and problem.
    """
    return _convert(cls, table, source, key)


# --------------------------------------------------------------------------------------------
# Conversion


def _join(key: str, sub: str) -> str:
    if not key:
        return sub
    return f"{key}{sub}" if sub.startswith("[") else f"{key}.{sub}"


def _describe(value: Any) -> str:
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {value!r}"
    return f"{type(value).__name__ if not isinstance(value, Decimal) else 'number'} {value}"


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if tp is float or tp is Fraction:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"an array of {_type_name(args[0])}"
        return f"an array of {len(args)} items"
    if origin is dict:
        return "a table"
    if dataclasses.is_dataclass(tp):
        return "a table"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp) if a is not type(None))
    return str(tp)


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _convert(tp: Any, value: Any, source: str, key: str) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) != 1:
            raise TypeError(f"unsupported union {tp!r} in config schema")
        return _convert(args[0], value, source, key)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float | Decimal):
            raise ConfigError(source, key, f"expected a number, got {_describe(value)}")
        result = float(value)
        if result != result or result in (float("inf"), float("-inf")):
            raise ConfigError(source, key, f"expected a finite number, got {value}")
        return result
    if tp is Fraction:
        if isinstance(value, bool) or not isinstance(value, int | Decimal):
            raise ConfigError(source, key, f"expected a number, got {_describe(value)}")
        if isinstance(value, Decimal) and not value.is_finite():
            raise ConfigError(source, key, f"expected a finite number, got {value}")
        return Fraction(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(source, key, f"expected an integer, got {_describe(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(source, key, f"expected true or false, got {_describe(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(source, key, f"expected a string, got {_describe(value)}")
        return value
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed or isinstance(value, bool) != isinstance(allowed[0], bool):
            raise ConfigError(source, key, f"expected {_type_name(tp)}, got {_describe(value)}")
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, list):
            raise ConfigError(source, key, f"expected {_type_name(tp)}, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(
                _convert(args[0], v, source, _join(key, f"[{i}]")) for i, v in enumerate(value)
            )
        if len(value) != len(args):
            raise ConfigError(
                source, key, f"expected an array of {len(args)} items, got {len(value)}"
            )
        return tuple(
            _convert(a, v, source, _join(key, f"[{i}]"))
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is dict:
        ktp, vtp = get_args(tp)
        if ktp is not str:
            raise TypeError("config dict keys must be str")
        if not isinstance(value, dict):
            raise ConfigError(source, key, f"expected a table, got {_describe(value)}")
        return {k: _convert(vtp, v, source, _join(key, k)) for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        return _convert_dataclass(tp, value, source, key)
    raise TypeError(f"unsupported type {tp!r} in config schema")


def _convert_dataclass(cls: type, value: Any, source: str, key: str) -> Any:
    if not isinstance(value, dict):
        raise ConfigError(source, key or "(top level)", f"expected a table, got {_describe(value)}")
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in value if k not in fields]
    if unknown:
        allowed = ", ".join(fields) or "(none)"
        raise ConfigError(source, _join(key, unknown[0]), f"unknown key; allowed here: {allowed}")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name in value:
            kwargs[name] = _convert(hints[name], value[name], source, _join(key, name))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(
                source, _join(key, name), f"missing required key ({_type_name(hints[name])})"
            )
    try:
        return cls(**kwargs)
    except FieldError as exc:
        raise ConfigError(source, _join(key, exc.field), exc.problem) from exc


# --------------------------------------------------------------------------------------------
# Documentation of fields


@cache
def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass: ``{field: docstring}``.

    The docstring of a field is the string literal written right after it in the class body,
    the convention used for every configuration dataclass of tcpf.
    """
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    body = ast.parse(src).body[0]
    assert isinstance(body, ast.ClassDef)
    docs: dict[str, str] = {}
    stmts = body.body
    for prev, stmt in itertools.pairwise(stmts):
        if (
            isinstance(prev, ast.AnnAssign)
            and isinstance(prev.target, ast.Name)
            and isinstance(stmt, ast.Expr)
            and isinstance(stmt.value, ast.Constant)
            and isinstance(stmt.value.value, str)
        ):
            docs[prev.target.id] = inspect.cleandoc(stmt.value.value)
    return docs


def _short_type(tp: Any) -> str:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return _short_type(args[0]) + " (optional)"
    if tp is float:
        return "number"
    if tp is Fraction:
        return "number (exact)"
    if tp is int:
        return "integer"
    if tp is bool:
        return "boolean"
    if tp is str:
        return "string"
    if origin is Literal:
        return " \\| ".join(f'`"{a}"`' for a in get_args(tp))
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            inner = args[0]
            if dataclasses.is_dataclass(inner):
                return "array of tables"
            return f"array of {_short_type(inner)}"
        return f"[{', '.join(_short_type(a) for a in args)}]"
    if origin is dict:
        return f"table of {_short_type(get_args(tp)[1])}"
    if dataclasses.is_dataclass(tp):
        return "table"
    return str(tp)


def _default_text(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        d = f.default
        if dataclasses.is_dataclass(d):
            return "(see table)"
        if d is None:
            return "—"
        if isinstance(d, tuple) and d and dataclasses.is_dataclass(d[0]):
            return "(see table)"
        return f"`{d!r}`".replace("|", "\\|")
    if f.default_factory is not dataclasses.MISSING:
        v = f.default_factory()
        return "(see table)" if dataclasses.is_dataclass(v) else f"`{v!r}`"
    return "**required**"


def _nested(tp: Any) -> type | None:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return _nested(args[0])
    if dataclasses.is_dataclass(tp):
        return tp
    if origin is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis and dataclasses.is_dataclass(args[0]):
            return args[0]
    return None


def schema_markdown(cls: type, table: str, *, array: bool = False) -> str:
    """Markdown reference of every key of ``cls`` (and of its nested tables), from the type
    hints, defaults and attribute docstrings. ``table`` is the TOML table name, e.g. ``mission``.
    """
    hints = _hints(cls)
    docs = field_docs(cls)
    title = f"[[{table}]]" if array else f"[{table}]"
    lines = [f"### `{title}`", ""]
    cls_doc = inspect.cleandoc(cls.__doc__ or "")
    if cls_doc:
        lines += [cls_doc.splitlines()[0], ""]
    lines += ["| key | type | default | meaning |", "| --- | --- | --- | --- |"]
    subs: list[str] = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        doc = " ".join(docs.get(f.name, "").split()).replace("|", "\\|")
        lines.append(f"| `{f.name}` | {_short_type(tp)} | {_default_text(f)} | {doc} |")
        sub = _nested(tp)
        if sub is not None:
            is_array = get_origin(tp) is tuple
            subs.append(schema_markdown(sub, f"{table}.{f.name}", array=is_array))
    return "\n".join(lines) + "\n" + "".join("\n" + s for s in subs)


# --------------------------------------------------------------------------------------------
# Writing


def _plain(value: Any) -> Any:
    """A dataclass tree as TOML-ready values (None fields omitted; Fractions as decimals)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {}
        for f in dataclasses.fields(value):
            if not f.init:
                continue
            v = getattr(value, f.name)
            if v is not None:
                out[f.name] = _plain(v)
        return out
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, Fraction):
        for k in range(19):
            scaled = value * 10**k
            if scaled.denominator == 1:
                return Decimal(scaled.numerator).scaleb(-k)
        raise ValueError(f"{value} has no exact decimal form; it cannot be written to TOML")
    return value


def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, Decimal):
        text = format(v, "f")
        return text if "." in text else text + ".0"
    if isinstance(v, float):
        if v != v or v in (float("inf"), float("-inf")):
            raise ValueError(f"{v} cannot be written to TOML by tcpf (finite numbers only)")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _emit(table: dict[str, Any], prefix: str, lines: list[str]) -> None:
    subs = []
    for k, v in table.items():
        if isinstance(v, dict) or _is_table_array(v):
            subs.append((k, v))
        else:
            lines.append(f"{k} = {_scalar(v)}")
    for k, v in subs:
        name = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            lines.append("")
            lines.append(f"[{name}]")
            _emit(v, name, lines)
        else:
            for item in v:
                lines.append("")
                lines.append(f"[[{name}]]")
                _emit(item, name, lines)


def to_toml(obj: Any, header: str = "") -> str:
    """Write a configuration dataclass as TOML that :func:`parse` reads back to an equal value.

    ``header`` lines are written first as comments. Fractions are written as exact decimals
    (a Fraction without one is an error); None fields are omitted (they are the defaults).
    """
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    _emit(_plain(obj), "", lines)
    return "\n".join(lines).lstrip("\n") + "\n"
