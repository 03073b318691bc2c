"""Clock seconds <-> the log's Unix-epoch nanoseconds.

Every MCAP ``log_time``/``publish_time`` and every message timestamp fieldnav writes is
nanoseconds since 1970-01-01 UTC, so logs of two runs, or of fieldnav and any other recorder on
the robot, line up, and a log says when its trial happened:

- on the robot the wall clock is read once at session start and the monotonic clock counts
  from there (:meth:`TimeBase.of_wall_clock`), so time never jumps within a session even if NTP
  or GNSS sets the wall clock meanwhile;
- in simulation the epoch is a fixed instant (:data:`SIM_EPOCH_NS` unless the user picks
  another), so same-seed sessions stay byte-identical.

The time base is recorded in each log's metadata (``clock_epoch_ns``) and in ``session.yaml``;
readers subtract it to get clock seconds back exactly (integer arithmetic). Logs written before
time bases existed have none and are read with epoch 0, as they were written.
"""

from __future__ import annotations

import datetime as dt
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from fieldnav.clock import Clock

NS = 1_000_000_000
SIM_EPOCH_NS = 1_735_689_600 * NS  # 2025-01-01T00:00:00Z: simulated sessions start here
METADATA_KEY = "clock_epoch_ns"


@dataclass(frozen=True, slots=True)
class TimeBase:
    """``epoch_ns``: the Unix time, in nanoseconds, of clock time 0."""

    epoch_ns: int = 0
    source: str = "none"  # "wall clock", "simulated" or "none" (logs from before time bases)

    def ns(self, t: float) -> int:
        """Clock seconds -> log nanoseconds."""
        return self.epoch_ns + round(t * NS)

    def seconds(self, ns: int) -> float:
        """Log nanoseconds -> clock seconds (exactly the quantised value :meth:`ns` came from)."""
        return (ns - self.epoch_ns) / NS

    @classmethod
    def of_wall_clock(cls, clock: Clock) -> TimeBase:
        """The robot's: the real-time clock read once, now, against ``clock``."""
        wall = time.time_ns()
        return cls(wall - round(clock.now() * NS), "wall clock")

    @classmethod
    def simulated(cls, epoch_ns: int = SIM_EPOCH_NS) -> TimeBase:
        return cls(epoch_ns, "simulated")

    @classmethod
    def from_metadata(cls, metadata: Mapping[str, Mapping[str, str]]) -> TimeBase:
        """The time base a log recorded (epoch 0 for a log from before time bases)."""
        for record in metadata.values():
            if METADATA_KEY in record:
                try:
                    return cls(int(record[METADATA_KEY]), record.get("clock_source", "unknown"))
                except ValueError:
                    break
        return cls()

    def metadata(self) -> dict[str, str]:
        return {METADATA_KEY: str(self.epoch_ns), "clock_source": self.source,
                "clock_epoch_utc": utc_iso(self.epoch_ns)}

    def record(self) -> dict[str, Any]:
        """For ``session.yaml``."""
        return {"epoch_ns": self.epoch_ns, "source": self.source,
                "epoch_utc": utc_iso(self.epoch_ns)}


def utc_iso(ns: int) -> str:
    return dt.datetime.fromtimestamp(ns / NS, tz=dt.UTC).isoformat().replace("+00:00", "Z")


def unix_ns(when: dt.datetime) -> int:
    """An aware datetime -> Unix nanoseconds (exact, integer arithmetic)."""
    d = when - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)
    return (d.days * 86_400 + d.seconds) * NS + d.microseconds * 1_000

