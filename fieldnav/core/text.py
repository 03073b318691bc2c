"""Small wording helpers: counts and lists read as English, in messages and reports."""

from __future__ import annotations


def plural(n: int, word: str, many: str | None = None) -> str:
    """``1 trial``, ``2 trials``: counts read as English, "1 trials" does not."""
    return f"{n} {word if n == 1 else many or word + 's'}"


def and_list(words: list[str]) -> str:
    """``a and b``, ``a, b and c``: a list read as English ("a and b and c" does not)."""
    return " and ".join(words) if len(words) < 3 else ", ".join(words[:-1]) + " and " + words[-1]
