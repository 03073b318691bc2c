"""What several test modules share: the drivers' ``on_message`` as a thread-safe record."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

GUARD_S = 10.0  # generous guard against hangs; never asserted as a duration


class Received:
    """``on_message(device, t, message, raw)`` for a driver: keeps every call, thread-safe."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.items: list[tuple[str, float, Any, bytes]] = []

    def __call__(self, name: str, t: float, msg: Any, raw: bytes) -> None:
        with self.lock:
            self.items.append((name, t, msg, raw))

    def messages(self, kind: type | None = None) -> list[Any]:
        """The messages so far (only those of ``kind``, if given)."""
        with self.lock:
            return [m for _, _, m, _ in self.items if kind is None or isinstance(m, kind)]

    def of(self, kind: type) -> list[tuple[float, Any]]:
        """``(t, message)`` of every message of ``kind`` so far."""
        with self.lock:
            return [(t, m) for _, t, m, _ in self.items if isinstance(m, kind)]

    def wait_for(self, pred: Callable[[list[Any]], bool]) -> list[Any]:
        """Poll (wall time, bounded by GUARD_S) until ``pred(messages)`` holds; the messages."""
        deadline = time.monotonic() + GUARD_S
        while not pred(self.messages()) and time.monotonic() < deadline:
            time.sleep(0.005)
        return self.messages()


def eventually(cond: Callable[[], bool], limit: float = GUARD_S) -> bool:
    """Poll (wall time) until ``cond()`` holds: whether it did within ``limit`` seconds (for a
    `finally`, where raising would hide the test's own failure)."""
    end = time.monotonic() + limit
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(0.01)
    return True


def wait_until(cond: Callable[[], bool], limit: float = GUARD_S) -> None:
    """Poll (wall time) until ``cond()`` holds; an AssertionError after ``limit`` seconds."""
    if not eventually(cond, limit):
        raise AssertionError("condition not met in time")


def command_app(register: Callable[[Any], None]) -> Any:
    """A typer app of one command module (its ``register``), for CliRunner tests that patch
    something inside the process (a full disk, a failing rename)."""
    import typer

    app = typer.Typer()

    @app.callback()
    def main() -> None:
        """test app"""

    register(app)
    return app
