"""YAML loading and validation helpers shared by every configuration reader.

All checks happen here, at the boundary, and raise :class:`~wheelrail_monitor.errors.ConfigError`
with a message that names the file, the dotted key and the offending value. Unknown keys get a
"did you mean" suggestion.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from wheelrail_monitor.errors import ConfigError

__all__ = [
    "load_yaml",
    "parse_yaml",
    "check_keys",
    "require_mapping",
    "get_float",
    "get_int",
    "get_bool",
    "get_str",
    "did_you_mean",
]


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e6`` / ``8.0e6`` as floats (YAML 1.2 style).

    PyYAML follows YAML 1.1, where an exponent needs a dot and a sign (``8.0e+6``); a user
    writing ``8.0e6`` would otherwise get the string ``'8.0e6'``.
    """


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+][0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def parse_yaml(text: str, *, name: str = "<string>", error: type[ConfigError] = ConfigError) -> Any:
    """Parse YAML text safely (nothing in it is ever executed); errors name ``name``."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise error(f"{name}: malformed YAML{where}: {problem}") from None


def load_yaml(path: str | Path, *, error: type[ConfigError] = ConfigError) -> Any:
    """Read a YAML file safely (``yaml.safe_load``: nothing in it is ever executed).

    Raises
    ------
    ConfigError
        If the file is missing, unreadable or not valid YAML; the message names the file.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{p}: file not found") from None
    except IsADirectoryError:
        raise error(f"{p}: is a directory, expected a YAML file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{p}: cannot read: {exc}") from None
    return parse_yaml(text, name=str(p), error=error)


def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """Return ``" (did you mean 'x'?)"`` for the closest choice, or ``""``."""
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _where(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def require_mapping(value: Any, where: str, *, error: type[ConfigError] = ConfigError) -> Mapping[str, Any]:
    """Check that ``value`` is a mapping with string keys (``None`` counts as empty)."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise error(f"{where or 'top level'}: expected a mapping, got {type(value).__name__} {value!r}")
    for k in value:
        if not isinstance(k, str):
            raise error(f"{where or 'top level'}: keys must be strings, got {k!r}")
    return value


def check_keys(
    mapping: Mapping[str, Any],
    allowed: Iterable[str],
    where: str,
    *,
    error: type[ConfigError] = ConfigError,
) -> None:
    """Raise if ``mapping`` holds a key outside ``allowed``; suggests the closest allowed key."""
    allowed = list(allowed)
    for k in mapping:
        if k not in allowed:
            raise error(f"unknown key '{_where(where, k)}'{did_you_mean(k, allowed)}")


def get_float(
    mapping: Mapping[str, Any],
    key: str,
    default: float | None,
    where: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    error: type[ConfigError] = ConfigError,
) -> float:
    """Read a finite real number, with an optional range ``[lo, hi]`` (``(lo, hi]`` if ``lo_open``)."""
    name = _where(where, key)
    if key not in mapping or mapping[key] is None:
        if default is None:
            raise error(f"missing key '{name}'")
        return float(default)
    v = mapping[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise error(f"'{name}' must be a number, got {v!r}")
    x = float(v)
    if not math.isfinite(x):
        raise error(f"'{name}' must be finite, got {v!r}")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        bound = f"> {lo:g}" if lo_open else f">= {lo:g}"
        raise error(f"'{name}' = {v!r} is out of range: must be {bound}")
    if hi is not None and x > hi:
        raise error(f"'{name}' = {v!r} is out of range: must be <= {hi:g}")
    return x


def get_int(
    mapping: Mapping[str, Any],
    key: str,
    default: int | None,
    where: str,
    *,
    lo: int | None = None,
    hi: int | None = None,
    error: type[ConfigError] = ConfigError,
) -> int:
    """Read an integer, with an optional inclusive range."""
    name = _where(where, key)
    if key not in mapping or mapping[key] is None:
        if default is None:
            raise error(f"missing key '{name}'")
        return int(default)
    v = mapping[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise error(f"'{name}' must be an integer, got {v!r}")
    if lo is not None and v < lo:
        raise error(f"'{name}' = {v!r} is out of range: must be >= {lo}")
    if hi is not None and v > hi:
        raise error(f"'{name}' = {v!r} is out of range: must be <= {hi}")
    return v


def get_bool(
    mapping: Mapping[str, Any],
    key: str,
    default: bool | None,
    where: str,
    *,
    error: type[ConfigError] = ConfigError,
) -> bool:
    """Read a boolean (YAML ``true``/``false`` only, not 0/1 or strings)."""
    name = _where(where, key)
    if key not in mapping or mapping[key] is None:
        if default is None:
            raise error(f"missing key '{name}'")
        return bool(default)
    v = mapping[key]
    if not isinstance(v, bool):
        raise error(f"'{name}' must be true or false, got {v!r}")
    return v


def get_str(
    mapping: Mapping[str, Any],
    key: str,
    default: str | None,
    where: str,
    *,
    choices: Iterable[str] | None = None,
    error: type[ConfigError] = ConfigError,
) -> str:
    """Read a string, optionally one of ``choices``."""
    name = _where(where, key)
    if key not in mapping or mapping[key] is None:
        if default is None:
            raise error(f"missing key '{name}'")
        return default
    v = mapping[key]
    if not isinstance(v, str):
        raise error(f"'{name}' must be a string, got {v!r}")
    if choices is not None:
        options = list(choices)
        if v not in options:
            raise error(f"'{name}' = {v!r} is not one of {', '.join(options)}{did_you_mean(v, options)}")
    return v
