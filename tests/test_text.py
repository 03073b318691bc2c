"""The commands' wording helpers."""

from __future__ import annotations

from fieldnav.core.text import and_list, plural


def test_counts_and_lists_read_as_english() -> None:
    assert (plural(1, "step"), plural(2, "step"), plural(0, "trial")) == \
        ("1 step", "2 steps", "0 trials")
    assert and_list(["current"]) == "current"
    assert and_list(["current", "obstacle"]) == "current and obstacle"
    # analyze had said "current and obstacle and wifi and slope and blocked"
    assert and_list(["current", "obstacle", "wifi", "slope"]) == \
        "current, obstacle, wifi and slope"
