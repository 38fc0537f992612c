"""Progress of a study on a terminal: runs done, failed, running and the time left, drawn by tqdm.

On a terminal it is tqdm's bar (its rate and estimate of the time left from
the runs done so far) with ``failed`` and ``running`` after it; on a pipe or
a log it prints one plain line, tqdm's meter in ASCII, every ``interval``
seconds and at the end, e.g. ``formation-study: 120/200 runs [00:41<00:27,
2.9 run/s] failed 3, running 2``.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class StudyProgress:
    """Counts finished runs; :meth:`update` after each, :meth:`close` at the end."""

    def __init__(self, total: int, stream: TextIO | None = None, *, enabled: bool = True, interval: float = 10.0, running=None, prog: str = "formation-study") -> None:
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and total > 0
        self.done = 0
        self.failed = 0
        self.interval = interval
        self.running = running  #: a callable giving the runs executing now
        self.prog = prog
        self.start = time.monotonic()
        self.last_line = -float("inf")
        self.bar = None
        if self.enabled and _isatty(self.stream):
            from tqdm import tqdm

            self.bar = tqdm(total=total, file=self.stream, unit="run", desc=prog, dynamic_ncols=True, leave=True)

    def update(self, row: dict) -> None:
        self.done += 1
        if row.get("status") != "completed":
            self.failed += 1
        if not self.enabled:
            return
        postfix = f"failed {self.failed}, running {self._running()}"
        if self.bar is not None:
            self.bar.set_postfix_str(postfix, refresh=False)
            self.bar.update(1)
            return
        now = time.monotonic()
        if now - self.last_line >= self.interval or self.done == self.total:
            self.last_line = now
            self._line(postfix)

    def _running(self) -> int:
        if self.running is None:
            return 0
        try:
            return int(self.running())
        except Exception:  # noqa: BLE001 - a progress figure only
            return 0

    def _line(self, postfix: str) -> None:
        from tqdm import tqdm

        meter = tqdm.format_meter(self.done, self.total, time.monotonic() - self.start, ascii=True, unit="run", prefix=self.prog)
        try:
            print(f"{meter} {postfix}", file=self.stream, flush=True)
        except (OSError, ValueError):
            pass

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _isatty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
