"""Validation at the boundary: every bad value becomes one ConfigError naming field, rule and value.

Messages follow the house form ``<field> must <rule>, got <value>`` so the command line can print
them as a single line and exit with status 2.
"""
from __future__ import annotations

import math
from typing import Any, Mapping


class ConfigError(ValueError):
    """Bad input: a config value, file or flag. ``str(err)`` is a complete one-line message."""

    def __init__(self, field: str, rule: str, value: Any):
        self.field, self.rule, self.value = field, rule, value
        super().__init__(f"{field} must {rule}, got {value!r}")


_ABSENT = object()


def _lookup(table: Mapping[str, Any], key: str, prefix: str, default: Any) -> tuple[str, Any]:
    """(dotted field name, value); the value is _ABSENT when the key is missing and has a default.

    A missing key without a default (``...``) is an error."""
    field = f"{prefix}.{key}" if prefix else key
    if key in table:
        return field, table[key]
    if default is ...:
        raise ConfigError(field, "be given", None)
    return field, _ABSENT


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def number(table: Mapping[str, Any], key: str, prefix: str, default: Any = ..., *,
           lo: float | None = None, hi: float | None = None,
           lo_open: bool = False, hi_open: bool = False) -> float:
    """Read ``table[key]`` as a finite float and check it lies in the given interval.

    ``prefix`` is the dotted path of ``table`` used in messages (``diaphragm`` → ``diaphragm.r``).
    """
    field, value = _lookup(table, key, prefix, default)
    if value is _ABSENT:
        return default
    if not _is_number(value) or not math.isfinite(float(value)):
        raise ConfigError(field, "be a finite number", value)
    value = float(value)
    if lo is not None or hi is not None:
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        interval = f"{left}{'-inf' if lo is None else _fmt(lo)}, {'inf' if hi is None else _fmt(hi)}{right}"
        bad_lo = lo is not None and (value <= lo if lo_open else value < lo)
        bad_hi = hi is not None and (value >= hi if hi_open else value > hi)
        if bad_lo or bad_hi:
            if lo is not None and hi is None and lo == 0:
                rule = "be positive" if lo_open else "be non-negative"
            else:
                rule = f"be in {interval}"
            raise ConfigError(field, rule, value)
    return value


def integer(table: Mapping[str, Any], key: str, prefix: str, default: Any = ..., *,
            lo: int | None = None, hi: int | None = None) -> int:
    """Read ``table[key]`` as an int within [lo, hi]."""
    field, value = _lookup(table, key, prefix, default)
    if value is _ABSENT:
        return default
    if not isinstance(value, int) or isinstance(value, bool):
        raise ConfigError(field, "be an integer", value)
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(field, f"be in [{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]", value)
    return value


def choice(table: Mapping[str, Any], key: str, prefix: str, options: tuple[str, ...], default: Any = ...) -> str:
    """Read ``table[key]`` as one of ``options``."""
    field, value = _lookup(table, key, prefix, default)
    if value is _ABSENT:
        return default
    if value not in options:
        raise ConfigError(field, "be one of " + ", ".join(options), value)
    return value


def vector(table: Mapping[str, Any], key: str, prefix: str, length: int, default: Any = ...) -> tuple[float, ...]:
    """Read ``table[key]`` as a list of ``length`` finite numbers."""
    field, value = _lookup(table, key, prefix, default)
    if value is _ABSENT:
        return default
    if (not isinstance(value, (list, tuple)) or len(value) != length
            or not all(_is_number(v) and math.isfinite(float(v)) for v in value)):
        raise ConfigError(field, f"be a list of {length} finite numbers", value)
    return tuple(float(v) for v in value)


def sub_table(table: Mapping[str, Any], key: str, prefix: str, required: bool = True) -> Mapping[str, Any]:
    """Return the nested table ``table[key]`` (an empty one when optional and absent)."""
    field = f"{prefix}.{key}" if prefix else key
    if key not in table:
        if required:
            raise ConfigError(field, "be given (a TOML table)", None)
        return {}
    value = table[key]
    if not isinstance(value, Mapping):
        raise ConfigError(field, "be a TOML table", value)
    return value


def no_unknown_keys(table: Mapping[str, Any], prefix: str, known: set[str]) -> None:
    """Reject typos: any key not in ``known``."""
    for key in table:
        if key not in known:
            field = f"{prefix}.{key}" if prefix else key
            raise ConfigError(field, "be a known key (" + ", ".join(sorted(known)) + ")", key)


def plain(obj: Any) -> Any:
    """Deep-copy a parsed TOML mapping into plain dicts and lists (JSON-able, comparable by content)."""
    if isinstance(obj, Mapping):
        return {str(k): plain(x) for k, x in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(x) for x in obj]
    return obj


def _fmt(x: float) -> str:
    return f"{x:g}"
