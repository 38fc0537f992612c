"""A child process's output as a reader thread collects it, and waits for lines in it (events, not time)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


class CollectedOutput:
    """Text that a reader thread appends (:meth:`add`) until the stream ends (:meth:`close`)."""

    def __init__(self) -> None:
        self.text = ""
        self.closed = False
        self._changed = threading.Condition()

    def add(self, text: str) -> None:
        with self._changed:
            self.text += text
            self._changed.notify_all()

    def close(self) -> None:
        with self._changed:
            self.closed = True
            self._changed.notify_all()

    @property
    def lines(self) -> list[str]:
        return self.text.splitlines()

    def first_line(self, matches: Callable[[str], bool], timeout: float) -> str | None:
        """The first line (collected so far or to come) that ``matches``, stripped, as soon as it is there.

        ``None`` if the stream ended without one, or ``timeout`` s passed (that bounds only a line
        that never comes).
        """
        deadline = time.monotonic() + timeout
        with self._changed:
            while True:
                for line in self.text.splitlines():
                    if matches(line):
                        return line.strip()
                left = deadline - time.monotonic()
                if self.closed or left <= 0:
                    return None
                self._changed.wait(left)

    def wait_closed(self, timeout: float) -> None:
        """Wait until the stream has ended and everything in it was collected."""
        with self._changed:
            self._changed.wait_for(lambda: self.closed, timeout)
