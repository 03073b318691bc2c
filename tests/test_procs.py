"""Whether a process runs, as `fieldnav sessions` (died or running) and workers ask it."""

from __future__ import annotations

import os
import subprocess
import sys
import time

from fieldnav.core.procs import pid_alive


def test_a_process_that_ended_is_not_alive_even_before_it_is_reaped() -> None:
    """A session killed with SIGKILL was listed as running while its process was a zombie."""
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        assert pid_alive(child.pid)
        child.kill()
        end = time.monotonic() + 10
        while time.monotonic() < end:  # the kernel marks it a zombie; nobody has reaped it yet
            with open(f"/proc/{child.pid}/stat", "rb") as f:
                if f.read().rsplit(b")", 1)[1].split()[0] == b"Z":
                    break
            time.sleep(0.01)
        assert not pid_alive(child.pid)
    finally:
        child.kill()
        child.wait()
    assert not pid_alive(child.pid)  # reaped: gone
    assert pid_alive(os.getpid())
