"""A child process stopped by a signal once it is ready (an event it shows: a file, a line), for the signal tests."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable

#: s: bounds only a hung child reaches (the waits end on the event)
SAFETY = 180.0


# formation-run whose progress bar, at the loop's first observed sample past the start, draws its line and
# holds the run there (in its observer call, as a slow observer would) until a signal stops it: a signal sent
# when that line is read then always meets a running loop, however late it is read and however fast the loop
# (the bar's own first line comes after a second of the loop, when a short run can already be at its end).
_HELD_AT_FIRST_PROGRESS = """
import sys, time
import formation.cli as cli
call = cli.ProgressBar.__call__
def call_and_hold(self, k, t, states, torques):
    if 0 < k < self.samples:
        self._draw(k, t, time.monotonic() - self.start_time)
        while True:
            time.sleep(0.01)
    return call(self, k, t, states, torques)
cli.ProgressBar.__call__ = call_and_hold
sys.exit(cli.main())
"""

#: ``formation-run`` (arguments follow) held at its first progress line until a signal (``--progress always``).
HELD_AT_FIRST_PROGRESS = [sys.executable, "-c", _HELD_AT_FIRST_PROGRESS]


# formation-run whose result.npz, once its temporary file is written, is held (in np.savez, before the
# rename) until a stop signal has come: a signal sent when that file is seen then always comes while the
# results are written, however late the file is seen.
_HELD_WHILE_THE_RESULT_IS_WRITTEN = """
import sys, time
import numpy as np
import formation.signals as signals
savez = np.savez
def savez_and_hold(file, *args, **kwargs):
    savez(file, *args, **kwargs)
    if ".result." in getattr(file, "name", ""):
        while not signals._State.pending:  # (held: the handler keeps it until the files are written)
            time.sleep(0.001)
np.savez = savez_and_hold
import formation.cli as cli
sys.exit(cli.main())
"""

#: ``formation-run`` (arguments follow) held while result.npz is written until a stop signal comes.
HELD_WHILE_THE_RESULT_IS_WRITTEN = [sys.executable, "-c", _HELD_WHILE_THE_RESULT_IS_WRITTEN]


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
