"""Small wording helpers shared by the commands."""

from __future__ import annotations


def plural(n: int, word: str, many: str | None = None) -> str:
    """``1 trial``, ``2 trials``: counts read as English, "1 trials" does not."""
    return f"{n} {word if n == 1 else many or word + 's'}"
