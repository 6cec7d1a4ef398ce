"""YAML loading and validation helpers shared by every configuration reader.

The checks raise :class:`~wheelrail_monitor.errors.ConfigError` (or the subclass passed as
``error``) with a message that names the file, the dotted key and the offending value; unknown
keys get a "did you mean" suggestion.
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
    "shown",
]


#: Deepest nesting of collections a configuration file may have.
MAX_DEPTH = 64
#: Most nodes a document may hold once its aliases are expanded (an alias "bomb" is refused).
MAX_NODES = 100_000


def _expanded_size(node: Any) -> int:
    """Nodes of the document ``node`` once its aliases are expanded (a shared node counted per
    use), at most :data:`MAX_NODES` + 1: computed on the composed DAG, before anything is built."""
    sizes: dict[int, int] = {}

    def size(n: Any) -> int:
        got = sizes.get(id(n))
        if got is not None:
            return got
        total = 1
        if isinstance(n, yaml.SequenceNode):
            total += sum(size(c) for c in n.value)
        elif isinstance(n, yaml.MappingNode):
            total += sum(size(k) + size(v) for k, v in n.value)
        total = min(total, MAX_NODES + 1)
        sizes[id(n)] = total
        return total

    return size(node)


def _check_size(node: Any) -> Any:
    if node is not None and _expanded_size(node) > MAX_NODES:
        raise yaml.composer.ComposerError(None, None, f"aliases expand to more than {MAX_NODES} nodes", node.start_mark)
    return node


def _too_deep(mark: Any) -> yaml.composer.ComposerError:
    return yaml.composer.ComposerError(None, None, f"nesting deeper than {MAX_DEPTH} levels", mark)


class _Strict:
    """What both loaders add to PyYAML's safe loading: a mapping that repeats a key is refused
    (PyYAML would keep the last one silently)."""

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):  # the mapping's own keys; merged ones (<<) may be overridden
            seen: dict[Any, Any] = {}
            for key_node, _ in node.value:
                if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                    key = self.construct_object(key_node, deep=False)  # type: ignore[attr-defined]  # a Constructor's
                    if key in seen:
                        raise yaml.constructor.ConstructorError(
                            None,
                            None,
                            f"duplicate key {key!r} (first on line {seen[key].line + 1})",
                            key_node.start_mark,
                        )
                    seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)  # type: ignore[misc]  # the Constructor's


class _Loader(_Strict, yaml.SafeLoader):
    """SafeLoader for configuration files: bounded, strict about keys, YAML 1.2 floats.

    * ``1e6`` / ``8.0e6`` are floats: PyYAML follows YAML 1.1, where an exponent needs a dot
      and a sign (``8.0e+6``); a user writing ``8.0e6`` would otherwise get a string.
    * A mapping that repeats a key is refused (PyYAML would keep the last one silently).
    * Nesting deeper than :data:`MAX_DEPTH` and documents whose aliases expand to more than
      :data:`MAX_NODES` nodes are refused before anything is built from them.

    The pure-Python reference; :class:`_CSafeLoader` does the same on libyaml where PyYAML has it.
    """

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _too_deep(self.peek_event().start_mark)  # type: ignore[no-untyped-call]  # PyYAML stubs: untyped
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def compose_document(self) -> Any:
        return _check_size(super().compose_document())


#: PyYAML was built with libyaml (its wheels are): configuration files are parsed by :class:`_CSafeLoader`.
WITH_LIBYAML: bool = bool(getattr(yaml, "__with_libyaml__", False))

if WITH_LIBYAML:

    class _CSafeLoader(_Strict, yaml.CSafeLoader):
        """:class:`_Loader` on libyaml's parser and composer (the package's fis.yaml in ~3 ms instead
        of ~15 ms; ``analyze`` reads three configuration files at every start): the same values
        and bounds (errors mostly at the same places, in libyaml's words: :func:`parse_yaml`).
        The nesting is checked on libyaml's event stream before it composes anything (its
        composer recurses in C, where no Python limit would stop a deep document), the expanded
        size on the composed nodes before anything is built."""

        def get_single_node(self) -> Any:
            return _check_size(super().get_single_node())


def _check_depth(text: str) -> None:
    """Refuse ``text`` when its nodes nest deeper than :data:`MAX_DEPTH` (a node counted as
    :class:`_Loader` counts it: a scalar or alias one level below its collection), at the
    refused node's start, from libyaml's events. Before that, libyaml's scanner (looking ahead)
    may stop at its own limit of 1000 flow levels: said the same way, at its place."""
    depth = 0
    try:
        for event in yaml.parse(text, Loader=yaml.CSafeLoader):
            if isinstance(event, yaml.CollectionEndEvent):
                depth -= 1
            elif isinstance(event, yaml.NodeEvent):  # a collection's start, a scalar, an alias
                if depth + 1 > MAX_DEPTH:
                    raise _too_deep(event.start_mark)
                if isinstance(event, yaml.CollectionStartEvent):
                    depth += 1
    except yaml.MarkedYAMLError as exc:
        if exc.problem == "exceeded maximum nesting depth":
            raise _too_deep(exc.problem_mark) from None
        raise


_FLOAT_1_2 = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+][0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)
_LOADERS: list[type[yaml.SafeLoader] | type[yaml.CSafeLoader]] = [_Loader, _CSafeLoader] if WITH_LIBYAML else [_Loader]
for _cls in _LOADERS:
    _cls.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_1_2, list("-+0123456789."))


def parse_yaml(
    text: str, *, name: str = "<string>", error: type[ConfigError] = ConfigError, libyaml: bool = WITH_LIBYAML
) -> Any:
    """Parse YAML text safely (nothing in it is ever executed); errors name ``name``.
    ``libyaml``: with :class:`_CSafeLoader` where PyYAML has libyaml (False: the pure-Python
    :class:`_Loader`: the same values and bounds; errors mostly at the same places, in each
    parser's own words; libyaml also takes a tab after ``key:``, which PyYAML refuses)."""
    try:
        if not (libyaml and WITH_LIBYAML):
            return yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
        _check_depth(text)
        return yaml.load(text, Loader=_CSafeLoader)  # noqa: S506 - _CSafeLoader is a CSafeLoader
    except UnicodeError as exc:  # libyaml on text that is not encodable (a lone surrogate)
        raise error(f"{name}: malformed YAML: {type(exc).__name__}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise error(f"{name}: malformed YAML{where}: {problem}") from None


def load_yaml(path: str | Path, *, error: type[ConfigError] = ConfigError) -> Any:
    """Read a YAML file safely (a ``yaml.SafeLoader``: nothing in it is ever executed).

    Raises
    ------
    ConfigError
        (or ``error``) If the file is missing, unreadable or not valid YAML; the message names
        the file.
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
    """Return ``" (did you mean 'x'?)"`` for the closest choice, or ``""``; a choice that differs
    only in case (``c_a`` for ``C_A``) is the closest."""
    options = list(choices)
    same = [c for c in options if c.lower() == word.lower()]
    if same:
        return f" (did you mean '{same[0]}'?)"
    lowered = {c.lower(): c for c in options}
    close = difflib.get_close_matches(word.lower(), list(lowered), n=1, cutoff=0.6)
    return f" (did you mean '{lowered[close[0]]}'?)" if close else ""


def _where(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def shown(value: Any, limit: int = 40) -> str:
    """``repr(value)`` cut to ``limit`` characters: an error line names a value, it never dumps a file."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def require_mapping(value: Any, where: str, *, error: type[ConfigError] = ConfigError) -> Mapping[str, Any]:
    """Check that ``value`` is a mapping with string keys (``None`` counts as empty)."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise error(f"{where or 'top level'}: expected a mapping, got {type(value).__name__} {shown(value)}")
    for k in value:
        if not isinstance(k, str):
            raise error(f"{where or 'top level'}: keys must be strings, got {shown(k)}")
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
