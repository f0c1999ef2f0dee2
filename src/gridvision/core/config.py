"""Loading frozen dataclasses from hand-written TOML, with errors that name file, key and range.

Every configurable field declares its unit, valid range and reason in ``dataclasses.field``
metadata via :func:`param`; the loader checks unknown keys, types and ranges against it and the
parameter table in ``docs/params.md`` is generated from the same metadata
(``python -m gridvision.tools.paramdoc``), so the two cannot drift apart.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any

__all__ = [
    "ConfigError",
    "param",
    "from_mapping",
    "to_mapping",
    "describe_fields",
    "load_toml",
    "check_quaternions",
    "read_text_file",
    "QUAT_NORM_TOLERANCE",
    "named_values",
]


class ConfigError(ValueError):
    """Bad configuration input; the message names the file, the key and what is accepted."""


def param(default, *, unit: str = "", doc: str, range: tuple | None = None, choices: tuple | None = None):
    """A dataclass field with documentation metadata.

    ``range`` is ``(lo, hi)`` inclusive (``None`` for open ends); ``choices`` lists accepted
    values for strings and enumerated integers.
    """
    meta = {"unit": unit, "doc": doc, "range": range, "choices": choices}
    if isinstance(default, (list, dict, set)):
        raise TypeError("mutable defaults are not allowed; use a tuple")
    return dataclasses.field(default=default, metadata=meta)


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp, where: str, meta: dict) -> Any:
    """Check ``value`` against the annotated type ``tp`` and the field's range/choices."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], where, meta)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]", meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{where}[{i}]", meta) for i, (v, a) in enumerate(zip(value, args)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    elif tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: {value!r} is not one of {', '.join(map(repr, choices))}")
    valid = meta.get("range")
    if valid is not None and isinstance(value, (int, float)):
        lo, hi = valid
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ConfigError(
                f"{where}: {value!r} is out of range [{_fmt(lo, '-inf')}, {_fmt(hi)}]"
                f"{(' ' + meta['unit']) if meta.get('unit') else ''}"
            )
    return value


def _fmt(x, open_end: str = "inf") -> str:
    return open_end if x is None else f"{x:g}"


def from_mapping(cls, data: Any, source: str, section: str, nested: dict | None = None):
    """Build dataclass ``cls`` from a TOML table ``data``.

    ``source`` (a file path or "preset NAME") and ``section`` (the dotted TOML key) appear in
    every error.  ``nested`` maps field names to callables ``(value, where) -> object`` for
    sub-tables and arrays of tables.  Validation in ``cls.__post_init__`` that raises
    ``ValueError`` is re-raised as :class:`ConfigError` with the location.
    """
    where0 = f"{source}: [{section}]" if section else f"{source}"
    if not isinstance(data, dict):
        raise ConfigError(f"{where0}: expected a table, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        key = f"{section}.{unknown[0]}" if section else unknown[0]
        raise ConfigError(
            f"{source}: {key}: unknown key {unknown[0]!r} (accepted keys"
            f"{' in [' + section + ']' if section else ''}: "
            f"{', '.join(sorted(fields))})"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        key = f"{section}.{name}" if section else name
        where = f"{source}: {key}"
        if nested and name in nested:
            kwargs[name] = nested[name](value, key)
        else:
            kwargs[name] = _coerce(value, hints[name], where, fields[name].metadata)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where0}: {exc}") from None


def to_mapping(obj) -> dict:
    """Dataclass -> plain dict of TOML-writable values (tuples become lists, None dropped)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if v is None:
            continue
        if dataclasses.is_dataclass(v):
            out[f.name] = to_mapping(v)
        elif isinstance(v, tuple) and v and dataclasses.is_dataclass(v[0]):
            out[f.name] = [to_mapping(x) for x in v]
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def describe_fields(cls) -> list[dict]:
    """Rows for the parameter table: name, type, default, range, unit, doc."""
    hints = typing.get_type_hints(cls)
    rows = []
    for f in dataclasses.fields(cls):
        if not f.metadata:
            continue
        m = f.metadata
        if m.get("choices") is not None:
            valid = " / ".join(map(str, m["choices"]))
        elif m.get("range") is not None:
            valid = f"[{_fmt(m['range'][0], '-inf')}, {_fmt(m['range'][1])}]"
        else:
            valid = "any"
        rows.append(
            {
                "name": f.name,
                "type": _type_name(hints[f.name]).replace("typing.", ""),
                "default": f.default,
                "range": valid,
                "unit": m.get("unit", ""),
                "doc": m["doc"],
            }
        )
    return rows


def load_toml(path: str | Path) -> dict:
    """Read a TOML file; a missing, unreadable or binary file or a syntax error becomes a
    :class:`ConfigError` naming the file."""
    import tomllib

    path = Path(path)
    text = read_text_file(path, "TOML file")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


# quaternions typed or printed by hand are rarely exactly unit length: within this relative
# distance of 1 they are normalised, beyond it refused (a sign of the wrong columns or units)
QUAT_NORM_TOLERANCE = 0.05


def check_quaternions(q, where) -> None:
    """Refuse quaternions ``(n, 4)`` that are non-finite, zero or whose norm is more than
    :data:`QUAT_NORM_TOLERANCE` from 1; ``where(i)`` names row ``i`` (file and line)."""
    import numpy as np

    q = np.asarray(q, float).reshape(-1, 4)
    finite = np.isfinite(q).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        raise ConfigError(f"{where(i)}: quaternion {_fmt_q(q[i])} is not finite")
    n = np.linalg.norm(q, axis=1)
    bad = np.abs(n - 1.0) > QUAT_NORM_TOLERANCE
    if bad.any():
        i = int(np.argmax(bad))
        what = "is zero" if n[i] < 1e-12 else f"has norm {n[i]:.6g}"
        raise ConfigError(
            f"{where(i)}: quaternion {_fmt_q(q[i])} {what}; a rotation needs a unit "
            f"quaternion (norms within {QUAT_NORM_TOLERANCE:g} of 1 are normalised)"
        )


def _fmt_q(q) -> str:
    return "(" + ", ".join(f"{x:g}" for x in q) + ")"


def read_text_file(path, what: str = "file") -> str:
    """A text file's contents; a missing file, a folder, an unreadable or a binary file becomes
    a :class:`ConfigError` naming the path."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a {what}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text {what} (byte {exc.start} is not UTF-8)") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None


def named_values(items, flag: str, value: str, names) -> dict:
    """``NAME=VALUE`` command-line items (``--sensor Q1=cam0/``, ``--source Q1=replay:DIR``) ->
    {name: value}; a ValueError naming ``flag`` for an item without both parts or a name given
    twice (``value`` is the word for VALUE in the message, ``names`` the rig's sensors)."""
    out = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        if not sep or not name or not text:
            raise ValueError(f"{flag} {item!r}: expected NAME={value} (sensors: {', '.join(names)})")
        if name in out:
            raise ValueError(f"{flag} {name}= given twice ({out[name]} and {text})")
        out[name] = text
    return out
