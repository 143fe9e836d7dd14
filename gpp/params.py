"""Parameter specifications and validation (Table 4.4 of the thesis).

Every problem is a frozen dataclass of parameters; each field carries its allowed range
in its metadata so that bad input is rejected with one line that names the parameter and
the range, and so that the CLI and TOML loaders need no per-field code.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any


class ParamError(ValueError):
    """A parameter is unknown, out of range or inconsistent with another one.

    The message is one line that names the parameter and what is allowed.
    """


def param(
    default: Any,
    help: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple | None = None,
    integer: bool = False,
) -> Any:
    """A dataclass field with a documented range, as in Table 4.4."""
    meta = dict(
        # A field whose default is a bool takes only booleans (see check_value).
        boolean=isinstance(default, bool) and choices is None and lo is None and hi is None,
        help=help,
        lo=lo,
        hi=hi,
        lo_open=lo_open,
        hi_open=hi_open,
        choices=choices,
        integer=integer,
    )
    return dataclasses.field(default=default, metadata=meta)


def describe_range(meta: Mapping[str, Any]) -> str:
    if meta.get("boolean"):
        return "true or false (or 1/0)"
    if meta.get("choices") is not None:
        return "one of {" + ", ".join(str(c) for c in meta["choices"]) + "}"
    lo, hi = meta.get("lo"), meta.get("hi")
    left = "(" if meta.get("lo_open") else "["
    right = ")" if meta.get("hi_open") or hi is None else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    kind = "an integer in " if meta.get("integer") else ""
    return f"{kind}{left}{lo_s}, {hi_s}{right}"


_BOOLEAN_WORDS = {"true": True, "1": True, "false": False, "0": False}


def _boolean(name: str, value: Any, allowed: str) -> bool:
    """True/False, 1/0, or the words true/false/1/0; anything else is an error (a
    non-empty string such as 'maybe' used to be silently true)."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in _BOOLEAN_WORDS:
        return _BOOLEAN_WORDS[value.strip().lower()]
    raise ParamError(f"parameter '{name}' = {value!r} is not a boolean: must be {allowed}")


def check_value(name: str, value: Any, meta: Mapping[str, Any]) -> Any:
    """Coerce and check one value; return the coerced value or raise ParamError."""
    allowed = describe_range(meta)
    if meta.get("boolean"):
        return _boolean(name, value, allowed)
    choices = meta.get("choices")
    if choices is not None:
        if isinstance(value, str) and True in choices:
            value = {"true": True, "false": False}.get(value.lower(), value)
        if value not in choices:
            raise ParamError(f"parameter '{name}' = {value!r} is not allowed: must be {allowed}")
        return value
    if isinstance(value, bool) and not isinstance(meta.get("lo"), bool):
        if meta.get("integer") or meta.get("lo") is not None or meta.get("hi") is not None:
            raise ParamError(f"parameter '{name}' = {value!r} is not a number: must be {allowed}")
        return value
    if meta.get("integer"):
        try:
            as_float = float(value)
        except (TypeError, ValueError):
            raise ParamError(
                f"parameter '{name}' = {value!r} is not a number: must be {allowed}"
            ) from None
        if not math.isfinite(as_float) or as_float != int(as_float):
            raise ParamError(f"parameter '{name}' = {value!r} is not an integer: must be {allowed}")
        value = int(as_float)
    elif meta.get("lo") is not None or meta.get("hi") is not None:
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ParamError(
                f"parameter '{name}' = {value!r} is not a number: must be {allowed}"
            ) from None
        if not math.isfinite(value):
            raise ParamError(f"parameter '{name}' = {value!r} is not finite: must be {allowed}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        raise ParamError(f"parameter '{name}' = {value!r} is out of range: must be {allowed}")
    if hi is not None and (value > hi or (meta.get("hi_open") and value == hi)):
        raise ParamError(f"parameter '{name}' = {value!r} is out of range: must be {allowed}")
    return value


def build(cls: type, overrides: Mapping[str, Any] | None = None, *, where: str = "") -> Any:
    """Construct dataclass ``cls`` from defaults plus ``overrides``, validating every field.

    Unknown names are rejected with the list of known ones; each value is range-checked
    and coerced; finally ``cls.check()`` (if any) validates combinations.
    """
    overrides = dict(overrides or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        known = ", ".join(sorted(fields))
        raise ParamError(f"unknown parameter '{unknown[0]}'{where}: known parameters are {known}")
    values = {}
    for name, f in fields.items():
        value = overrides.get(name, f.default)
        values[name] = check_value(name, value, f.metadata) if f.metadata else value
    obj = cls(**values)
    check = getattr(obj, "check", None)
    if callable(check):
        check()
    return obj


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """Parse ``name=value`` strings from the command line (values as TOML-ish literals)."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ParamError(f"parameter override '{item}' must look like name=value")
        name, raw = item.split("=", 1)
        name = name.strip().replace("-", "_")
        out[name] = _literal(raw.strip())
    return out


def _literal(raw: str) -> Any:
    # Only true/false are boolean words: 'yes', 'on', 'maybe' stay strings, so a boolean
    # parameter rejects them in check_value instead of guessing.
    low = raw.lower()
    if low == "true":
        return True
    if low == "false":
        return False
    try:
        return int(raw)
    except ValueError:
        pass
    try:
        return float(raw)
    except ValueError:
        return raw


def field_help(cls: type) -> list[tuple[str, Any, str, str]]:
    """(name, default, range, help) for every field: used by ``gpp problems``."""
    rows = []
    for f in dataclasses.fields(cls):
        if f.metadata:
            rows.append((f.name, f.default, describe_range(f.metadata), f.metadata["help"]))
    return rows
