"""The live display of ``explore`` and its keys (space: pause/resume, q: finish the trial, then
stop; Ctrl-C: stop now)."""

from __future__ import annotations

import math
import os
import select
import sys
import threading
import time
from typing import Any

from rich.console import Group
from rich.markup import escape
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from fieldnav.trial.explore import Controls, LiveStatus


def render(st: LiveStatus) -> Any:
    wall = time.monotonic() - st.started_wall
    done = st.completed + st.ended_early
    per_hour = done / wall * 3600 if wall > 0 else 0.0
    top = Table.grid(padding=(0, 2))
    for _ in range(4):
        top.add_column()
    nav = st.nav
    wp = f"{nav.index + 1 if nav and nav.index < nav.count else nav.count if nav else 0}/" \
         f"{nav.count if nav else 0}"
    dist = f"{nav.distance:.1f} m" if nav and nav.distance is not None else "-"
    err = (f"{round(math.degrees(nav.heading_error)) + 0:+d} deg"  # never "-0 deg"
           if nav and nav.heading_error is not None else "-")
    mode = ("PAUSED" if st.paused else nav.mode.value.upper()) if nav else "starting"
    top.add_row("trial", f"[bold]{st.trial}/{st.trials}[/]", "cost map", f"[bold]{escape(st.cost_map)}[/]")
    top.add_row("route", f"{st.start} -> {st.goal}", "waypoint", wp)
    top.add_row("mode", f"[cyan]{mode}[/]", "distance", dist)
    top.add_row("heading error", err, "current", f"{st.current_a:.2f} A" if st.current_a is not None else "-")
    top.add_row("obstacle", "[red]yes[/]" if st.obstacle else "no", "robot time", f"{st.sim_time:.1f} s")
    top.add_row("completed", f"{st.completed} (+{st.ended_early} ended early)", "trials/hour",
                f"{per_hour:.0f}")
    health = Table("device", "rate", "age", "errors", box=None, padding=(0, 2))
    for name, h in st.health.items():
        age = h.age(st.sim_time)
        if age is not None:  # a message stamped after the display's tick is fresh, not from the future
            age = max(0.0, age)
        health.add_row(name, f"{h.rate_hz:.0f} Hz", f"{age:.2f} s" if age is not None else "-",
                       str(h.errors))
    events = Text("\n".join(st.events[-4:]), style="dim")
    keys = Text("space pause/resume   q finish this trial, then stop   Ctrl-C stop now",
                style="dim italic")
    return Panel(Group(top, Text(""), health, Text(""), events, keys), title="fieldnav explore")


class KeyReader:
    """Reads single keys from a terminal in a thread; does nothing when stdin is not a TTY."""

    def __init__(self, controls: Controls, status: LiveStatus) -> None:
        self.controls = controls
        self.status = status
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._saved: Any = None

    def __enter__(self) -> KeyReader:
        if sys.stdin.isatty():
            import termios
            import tty

            fd = sys.stdin.fileno()
            self._saved = termios.tcgetattr(fd)
            tty.setcbreak(fd)
            self._thread = threading.Thread(target=self._run, name="keys", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._saved is not None:
            import termios

            termios.tcsetattr(sys.stdin.fileno(), termios.TCSADRAIN, self._saved)

    def _run(self) -> None:
        fd = sys.stdin.fileno()
        while not self._stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.2)
            if not ready:
                continue
            key = os.read(fd, 1)
            with self.controls.lock:
                if key == b" ":
                    self.controls.paused = not self.controls.paused
                    self.status.event("paused by the user" if self.controls.paused else "resumed")
                elif key in (b"q", b"Q"):
                    self.controls.finish_after_trial = True
                    self.status.event("q: finishing this trial, then stopping")
