"""Typed, validated reading of YAML sections, so every bad field is named with its file.

Every reader raises :class:`FieldnavError` with one sentence such as
``sites/x.yaml: grid.spacing_m must be a number > 0, got 'abc'``.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import reprlib
import select
import stat
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from fieldnav.core.errors import FieldnavError

T = TypeVar("T")
_MISSING: Any = object()


FIFO_WAIT_S = 10.0  # how long a named pipe may stay silent before it is called empty


def read_input(path: Path, max_bytes: int) -> bytes:
    """A file the user named, or one sentence saying why it cannot be read.

    At most ``max_bytes`` are read, so a pipe (``<(...)`` works) or a device such as
    ``/dev/zero`` named by mistake is refused instead of filling the memory.
    """
    try:
        # a FIFO nobody writes to would block open() for ever: open without waiting, give a
        # writer FIFO_WAIT_S to say something, then read as usual (`<(...)` has its writer)
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        with os.fdopen(fd, "rb") as f:
            if stat.S_ISFIFO(os.fstat(fd).st_mode) and not select.select([fd], [], [],
                                                                         FIFO_WAIT_S)[0]:
                raise FieldnavError(f"{path}: is a pipe nothing wrote to within "
                                    f"{FIFO_WAIT_S:g} s")
            os.set_blocking(fd, True)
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
    if isinstance(value, bool) or value is None:  # as the YAML said it: true, not True
        return {True: "true", False: "false", None: "null"}[value]
    try:
        text = _quoter.repr(value)
    except ValueError:  # an integer with more digits than Python will print
        return "a number too long to show"
    if len(text) > MAX_QUOTE_CHARS:
        text = text[: MAX_QUOTE_CHARS - 3] + "..."
    return text


def _near_miss(word: str, candidates: list[str]) -> str | None:
    """The candidate ``word`` looks like a misspelling of (or of which it is one), if any."""
    close = difflib.get_close_matches(word, candidates, n=1, cutoff=0.75)
    return close[0] if close else None


def clip(text: str) -> str:
    """``text`` cut to :data:`MAX_QUOTE_CHARS` (a field name can be as long as the file)."""
    return text if len(text) <= MAX_QUOTE_CHARS else text[: MAX_QUOTE_CHARS - 3] + "..."


# YAML 1.1 (PyYAML) reads ``1e9`` as a string: its floats need a dot and a signed exponent. YAML
# 1.2's core schema reads it as the number it is; these are the 1.2 floats that carry an exponent
# (the ones without one already read alike). Set on subclasses only: yaml.SafeLoader stays as is.
_EXPONENT_FLOAT = re.compile(r"^[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)[eE][-+]?[0-9]+$")
_FLOAT_FIRST = list("-+0123456789.")
_FLOAT_TAG = "tag:yaml.org,2002:float"
_MERGE_TAG = "tag:yaml.org,2002:merge"
_VALUE_TAG = "tag:yaml.org,2002:value"
_LINE_BREAK = re.compile("\r\n|[\n\r\x85\u2028\u2029]")  # what YAML's marks count as a line


class _Loader(yaml.SafeLoader):
    """SafeLoader that reads ``1e9`` as a float, so a range check, not a type error, answers it."""


class _Dumper(yaml.SafeDumper):
    """SafeDumper that quotes a string such as ``1e3``, which :class:`_Loader` would read as a
    float: what :func:`dump_yaml` writes, :func:`load_yaml_text` reads back the same."""


_Loader.add_implicit_resolver(_FLOAT_TAG, _EXPONENT_FLOAT, _FLOAT_FIRST)
_Dumper.add_implicit_resolver(_FLOAT_TAG, _EXPONENT_FLOAT, _FLOAT_FIRST)


def dump_yaml(data: Any) -> str:
    """``yaml.safe_dump(data, sort_keys=False)``, but round-tripping through this module's reader
    (a site named ``1e3`` written plain by ``safe_dump`` would come back as 1000.0)."""
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False)


def _where(mark: Any) -> str:
    return f"line {mark.line + 1}, column {mark.column + 1}"


def _expanded_size(root: yaml.Node, limit: int, source: str) -> int:
    """Nodes the document would have with every alias expanded (memoised, so an alias bomb is
    measured in time proportional to its text, not its expansion); stops counting at limit.

    An alias inside the node it names (``&a [*a]``) would make the count endless; it is refused,
    since no config field holds a recursive structure.
    """
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()  # counting begun, not finished: the path from the root here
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
        if done:  # every child is counted by now (or was refused as a cycle)
            open_nodes.discard(id(node))
            sizes[id(node)] = min(limit + 1, 1 + sum(sizes[id(c)] for c in children))
            continue
        if id(node) in open_nodes:  # reached again from inside itself
            raise FieldnavError(
                f"{source}: an alias refers to itself (a recursive structure, anchored at "
                f"{_where(node.start_mark)}), which no config field can hold"
            )
        open_nodes.add(id(node))
        stack.append((node, True))
        stack.extend((c, False) for c in children if id(c) not in sizes)
    return sizes[id(root)]


def _refuse_duplicate_keys(root: yaml.Node, loader: _Loader, source: str) -> None:
    """A key written twice in one mapping (``rows: 7`` ... ``rows: 8``) is refused: YAML forbids it
    and PyYAML would silently keep the last, so one of the user's values would be ignored.

    Keys compare as the values they read as (``rows`` and ``"rows"`` are one key, as in the dict).
    Merge keys (``<<: *base``) are not duplicates: overriding what they bring in is their purpose.
    """
    seen: set[int] = set()
    # (index of the parent label, this label) per entry: a path is built only for the message
    labels: list[tuple[int, str]] = []
    stack: list[tuple[yaml.Node, int]] = [(root, -1)]
    while stack:
        node, at = stack.pop()
        if id(node) in seen:
            continue
        seen.add(id(node))
        if isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                labels.append((at, f"[{i}]"))
                stack.append((item, len(labels) - 1))
        elif isinstance(node, yaml.MappingNode):
            first: dict[Any, yaml.Node] = {}
            for key_node, value_node in node.value:
                if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == _MERGE_TAG:
                    continue  # a collection as key is refused by the constructor anyway
                labels.append((at, str(key_node.value)))
                key = "=" if key_node.tag == _VALUE_TAG else loader.construct_object(key_node)
                try:
                    earlier = first.get(key)
                except TypeError:  # unhashable: the constructor names it
                    continue
                if earlier is not None:
                    a, b = earlier.start_mark, key_node.start_mark
                    where = (f"lines {a.line + 1} and {b.line + 1}" if a.line != b.line
                             else f"line {a.line + 1}, columns {a.column + 1} and {b.column + 1}")
                    raise FieldnavError(
                        f"{source}: {clip(_path(labels, len(labels) - 1))} appears twice in one "
                        f"mapping, at {where} (only one can hold: remove the other)"
                    )
                first[key] = key_node
                stack.append((value_node, len(labels) - 1))


def _path(labels: list[tuple[int, str]], at: int) -> str:
    """The dotted field name of ``labels[at]``, as :class:`Section` names fields."""
    parts: list[str] = []
    while at >= 0:
        at, label = labels[at]
        parts.append(label)
    text = ""
    for part in reversed(parts):
        text += part if part.startswith("[") or not text else f".{part}"
    return text


def _line_col(text: str, pos: int) -> str:
    """``line L, column C`` of a character index, counting line breaks as YAML's marks do."""
    breaks = list(_LINE_BREAK.finditer(text, 0, pos))
    start = breaks[-1].end() if breaks else 0
    return f"line {len(breaks) + 1}, column {pos - start + 1}"


def load_yaml_text(text: str, source: str) -> Any:
    """Parse YAML with bounds: one sentence naming ``source`` for malformed YAML (a NUL or other
    character YAML refuses included), a document that would expand past :data:`MAX_YAML_NODES`
    (alias bomb) or that contains itself through an alias, a key given twice in one mapping, or
    nesting too deep to read."""
    try:
        loader = _Loader(text)  # checks every character up front
    except yaml.reader.ReaderError as exc:
        char = f"#x{exc.character:04x}" if isinstance(exc.character, int) else repr(exc.character)
        raise FieldnavError(f"{source}: is not valid YAML at {_line_col(text, exc.position)} "
                            f"(unacceptable character {char}: {exc.reason})") from None
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        size = _expanded_size(node, MAX_YAML_NODES, source)
        if size > MAX_YAML_NODES:
            raise FieldnavError(
                f"{source}: expands to more than {MAX_YAML_NODES:,} values "
                "(aliases repeated within aliases?); refusing to read it"
            )
        _refuse_duplicate_keys(node, loader, source)
        return loader.construct_document(node)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at {_where(mark)}" if mark is not None else ""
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
        raise FieldnavError(f"{path}: is not a text file (byte {exc.start} is not UTF-8); a "
                            "YAML file was expected") from None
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
        return _near_miss(key, [str(k) for k in self.data if k not in self._read and k != key])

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
        if isinstance(value, bool | int | float):  # `name: 1e3`, `yes`: a plain scalar YAML typed
            kind = "true or false" if isinstance(value, bool) else "a number"
            raise self.fail(key, f"must be a string, got {quote(value)} (YAML reads it as {kind}; "
                                 "put it in quotes to keep it text)")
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
            first = str(extra[0])
            # the fields this section knows are the ones read: a default left in place is read too
            near = _near_miss(first, sorted(k for k in self._read if k not in self.data))
            raise FieldnavError(
                f"{self.source}: unknown field {clip(self.name(first))}"
                + (f" (did you mean {self.name(near)}?)" if near else "")
                + (f" (and {len(extra) - 1} more)" if len(extra) > 1 else "")
            )

    def __iter__(self) -> Iterator[str]:
        return iter(self.data)
