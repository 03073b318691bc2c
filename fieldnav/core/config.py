"""Typed, validated reading of YAML sections, so every bad field is named with its file.

Every reader raises :class:`FieldnavError` with one sentence such as
``sites/x.yaml: grid.spacing_m must be a number > 0, got 'abc'``.
"""

from __future__ import annotations

import difflib
import math
import reprlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from fieldnav.core.errors import FieldnavError

T = TypeVar("T")
_MISSING: Any = object()


def read_input(path: Path, max_bytes: int) -> bytes:
    """A file the user named, or one sentence saying why it cannot be read.

    At most ``max_bytes`` are read, so a pipe (``<(...)`` works) or a device such as
    ``/dev/zero`` named by mistake is refused instead of filling the memory.
    """
    try:
        with path.open("rb") as f:
            data = f.read(max_bytes + 1)
        if len(data) > max_bytes:
            raise FieldnavError(f"{path}: holds more than {max_bytes:,} bytes, more than this "
                                "kind of file ever does; refusing to read it")
        return data
    except FileNotFoundError:
        raise FieldnavError(f"{path}: no such file") from None
    except OSError as exc:
        raise FieldnavError(f"{path}: cannot be read ({exc.strerror or exc})") from None


# Bounds on what a config file may be: a site file is a few kB; these leave room for surveys
# and long exclusion lists while refusing a YAML alias bomb before anything expands it.
MAX_CONFIG_BYTES = 16 * 1024 * 1024
MAX_YAML_NODES = 1_000_000  # counted as if every alias were expanded
MAX_QUOTE_CHARS = 80

_quoter = reprlib.Repr()
_quoter.maxlevel = 2
_quoter.maxlist = _quoter.maxtuple = _quoter.maxdict = _quoter.maxset = 4
_quoter.maxstring = _quoter.maxother = 40
_quoter.maxlong = 40


def quote(value: Any) -> str:
    """A bounded ``repr`` for error messages: a huge or self-similar value (an alias bomb) is
    shown by its first few items, never expanded."""
    try:
        text = _quoter.repr(value)
    except ValueError:  # an integer with more digits than Python will print
        return "a number too long to show"
    if len(text) > MAX_QUOTE_CHARS:
        text = text[: MAX_QUOTE_CHARS - 3] + "..."
    return text


def clip(text: str) -> str:
    """``text`` cut to :data:`MAX_QUOTE_CHARS` (a field name can be as long as the file)."""
    return text if len(text) <= MAX_QUOTE_CHARS else text[: MAX_QUOTE_CHARS - 3] + "..."


def _expanded_size(root: yaml.Node, limit: int) -> int:
    """Nodes the document would have with every alias expanded (memoised, so an alias bomb is
    measured in time proportional to its text, not its expansion); stops counting at limit."""
    sizes: dict[int, int] = {}
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        if id(node) in sizes:
            continue
        if isinstance(node, yaml.MappingNode):
            children = [c for pair in node.value for c in pair]
        elif isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        else:
            children = []
        if done:
            sizes[id(node)] = min(limit + 1, 1 + sum(sizes.get(id(c), 0) for c in children))
            continue
        stack.append((node, True))
        stack.extend((c, False) for c in children if id(c) not in sizes)
    return sizes[id(root)]


def load_yaml_text(text: str, source: str) -> Any:
    """Parse YAML with bounds: one sentence naming ``source`` for malformed YAML, a document
    that would expand past :data:`MAX_YAML_NODES` (alias bomb), or nesting too deep to read."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        size = _expanded_size(node, MAX_YAML_NODES)
        if size > MAX_YAML_NODES:
            raise FieldnavError(
                f"{source}: expands to more than {MAX_YAML_NODES:,} values "
                "(aliases repeated within aliases?); refusing to read it"
            )
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "malformed YAML"
        raise FieldnavError(f"{source}: is not valid YAML{where} ({problem})") from None
    except RecursionError:
        raise FieldnavError(f"{source}: is nested too deeply to be a config file") from None
    except ValueError as exc:  # e.g. an integer longer than Python converts
        raise FieldnavError(f"{source}: has a value that cannot be read ({quote(str(exc))})") from None
    finally:
        loader.dispose()


def load_yaml_mapping(path: Path) -> dict[str, Any]:
    """Read a YAML file whose top level must be a mapping."""
    try:
        size = path.stat().st_size
    except OSError:
        size = 0  # read_input names the problem
    if size > MAX_CONFIG_BYTES:
        raise FieldnavError(
            f"{path}: is {size:,} bytes, more than any config file "
            f"({MAX_CONFIG_BYTES:,}); refusing to read it"
        )
    try:
        text = read_input(path, MAX_CONFIG_BYTES).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FieldnavError(f"{path}: cannot be read ({exc})") from None
    data = load_yaml_text(text, str(path))
    if not isinstance(data, dict):
        raise FieldnavError(f"{path}: the top level must be a mapping of fields")
    return data


class Section:
    """A mapping read from a config file, with typed accessors that name the field on error."""

    def __init__(self, data: Mapping[str, Any], source: str, prefix: str = "") -> None:
        self.data = data
        self.source = source
        self.prefix = prefix
        self._read: set[str] = set()

    def name(self, key: str) -> str:
        return f"{self.prefix}{key}"

    def fail(self, key: str, what: str) -> FieldnavError:
        return FieldnavError(f"{self.source}: {self.name(key)} {what}")

    def has(self, key: str) -> bool:
        return key in self.data and self.data[key] is not None

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        self._read.add(key)
        if key not in self.data or self.data[key] is None:
            if default is _MISSING:
                typo = self._typo_of(key)
                if typo is not None:  # `spacng_m` is the problem, not a missing `spacing_m`
                    raise FieldnavError(f"{self.source}: unknown field {self.name(typo)} "
                                        f"(did you mean {self.name(key)}?)")
                raise FieldnavError(f"{self.source}: missing field {self.name(key)}")
            return default
        return self.data[key]

    def _typo_of(self, key: str) -> str | None:
        """A field present here, not read yet, that looks like a misspelling of ``key``."""
        unread = [str(k) for k in self.data if k not in self._read and k != key]
        close = difflib.get_close_matches(key, unread, n=1, cutoff=0.75)
        return close[0] if close else None

    def section(self, key: str, required: bool = False) -> Section:
        value = self.raw(key, _MISSING if required else {})
        if not isinstance(value, Mapping):
            raise self.fail(key, f"must be a mapping, got {quote(value)}")
        return Section(value, self.source, f"{self.name(key)}.")

    def number(
        self,
        key: str,
        default: float | None = None,
        *,
        minimum: float | None = None,
        maximum: float | None = None,
        exclusive_minimum: bool = False,
    ) -> float:
        value = self.raw(key, _MISSING if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise self.fail(key, f"must be a number, got {quote(value)}")
        value = float(value)
        if minimum is not None and (value < minimum or (exclusive_minimum and value == minimum)):
            op = ">" if exclusive_minimum else ">="
            raise self.fail(key, f"must be {op} {minimum:g}, got {value:g}")
        if maximum is not None and value > maximum:
            raise self.fail(key, f"must be <= {maximum:g}, got {value:g}")
        return value

    def integer(
        self, key: str, default: int | None = None, *, minimum: int | None = None,
        maximum: int | None = None,
    ) -> int:
        value = self.raw(key, _MISSING if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be a whole number, got {quote(value)}")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {quote(value)}")
        if maximum is not None and value > maximum:
            raise self.fail(key, f"must be <= {maximum}, got {quote(value)}")
        return value

    def string(self, key: str, default: str | None = None, *, choices: tuple[str, ...] = ()) -> str:
        value = self.raw(key, _MISSING if default is None else default)
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {quote(value)}")
        if choices and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}, got {quote(value)}")
        return value

    def boolean(self, key: str, default: bool | None = None) -> bool:
        value = self.raw(key, _MISSING if default is None else default)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {quote(value)}")
        return value

    def sequence(self, key: str, default: list[Any] | None = None) -> list[Any]:
        value = self.raw(key, _MISSING if default is None else default)
        if not isinstance(value, list):
            raise self.fail(key, f"must be a list, got {quote(value)}")
        return value

    def unknown_keys(self) -> list[str]:
        return [k for k in self.data if k not in self._read]

    def reject_unknown(self) -> None:
        """Catch typos: a field nobody read is an error, not silently ignored."""
        extra = self.unknown_keys()
        if extra:
            raise FieldnavError(
                f"{self.source}: unknown field {clip(self.name(str(extra[0])))}"
                + (f" (and {len(extra) - 1} more)" if len(extra) > 1 else "")
            )

    def __iter__(self) -> Iterator[str]:
        return iter(self.data)
