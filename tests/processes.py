"""A child process stopped by a signal once it is ready (an event it shows: a file, a line), for the signal tests."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable

#: s: bounds only a hung child reaches (the waits end on the event)
SAFETY = 180.0


def signal_when(child: subprocess.Popen, ready: Callable[[], bool], signum: int, poll: float = 0.005) -> tuple[str, str]:
    """Send ``signum`` to ``child`` once ``ready()`` (checked every ``poll`` s while it runs); its stdout and stderr.

    The child is killed if it outlives :data:`SAFETY`; a child that ended before it was ready
    gets no signal (its exit code tells).
    """
    try:
        deadline = time.monotonic() + SAFETY
        while not ready() and child.poll() is None and time.monotonic() < deadline:
            time.sleep(poll)
        if child.poll() is None:
            child.send_signal(signum)
        return child.communicate(timeout=SAFETY)
    finally:
        if child.poll() is None:
            child.kill()
