"""Typed, validated reading of YAML sections, so every bad field is named with its file.

Every reader raises :class:`FieldnavError` with one sentence such as
``sites/x.yaml: grid.spacing_m must be a number > 0, got 'abc'``.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from fieldnav.core.errors import FieldnavError

T = TypeVar("T")
_MISSING: Any = object()


def read_input(path: Path) -> bytes:
    """A file the user named, or one sentence saying why it cannot be read."""
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise FieldnavError(f"{path}: no such file") from None
    except OSError as exc:
        raise FieldnavError(f"{path}: cannot be read ({exc.strerror or exc})") from None


def load_yaml_mapping(path: Path) -> dict[str, Any]:
    """Read a YAML file whose top level must be a mapping."""
    try:
        text = read_input(path).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise FieldnavError(f"{path}: cannot be read ({exc})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "malformed YAML"
        raise FieldnavError(f"{path}: is not valid YAML{where} ({problem})") from None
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
            raise self.fail(key, f"must be a mapping, got {value!r}")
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
            raise self.fail(key, f"must be a number, got {value!r}")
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
            raise self.fail(key, f"must be a whole number, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.fail(key, f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise self.fail(key, f"must be <= {maximum}, got {value}")
        return value

    def string(self, key: str, default: str | None = None, *, choices: tuple[str, ...] = ()) -> str:
        value = self.raw(key, _MISSING if default is None else default)
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, got {value!r}")
        if choices and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def boolean(self, key: str, default: bool | None = None) -> bool:
        value = self.raw(key, _MISSING if default is None else default)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, got {value!r}")
        return value

    def sequence(self, key: str, default: list[Any] | None = None) -> list[Any]:
        value = self.raw(key, _MISSING if default is None else default)
        if not isinstance(value, list):
            raise self.fail(key, f"must be a list, got {value!r}")
        return value

    def unknown_keys(self) -> list[str]:
        return [k for k in self.data if k not in self._read]

    def reject_unknown(self) -> None:
        """Catch typos: a field nobody read is an error, not silently ignored."""
        extra = self.unknown_keys()
        if extra:
            raise FieldnavError(
                f"{self.source}: unknown field {self.name(str(extra[0]))}"
                + (f" (and {len(extra) - 1} more)" if len(extra) > 1 else "")
            )

    def __iter__(self) -> Iterator[str]:
        return iter(self.data)
