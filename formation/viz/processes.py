"""The viewer's helper processes (the stream's sender, the figures): how they start and how they end.

Both are :mod:`multiprocessing` processes of the ``spawn`` context: a fresh
interpreter that imports only what its work needs, never a fork of a
process that may hold threads (a library user's, a test runner's). Both are
daemons, so a parent that exits normally ends them, and each watches its
parent (:func:`exit_with_parent`), so a parent killed outright, which runs no
exit handler, ends them too: a run that dies leaves nothing running.
"""

from __future__ import annotations

import multiprocessing
import os
import threading

__all__ = ["exit_with_parent", "spawn_context"]


def spawn_context():
    """The :mod:`multiprocessing` context the viewer's processes start in (``spawn``)."""
    return multiprocessing.get_context("spawn")


def exit_with_parent() -> None:
    """In a child process: end it the moment its parent is gone (a thread waits on the parent's sentinel)."""
    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        parent.join()  # returns when the parent's sentinel closes: the parent ended, however
        os._exit(0)

    threading.Thread(target=watch, name="formation-parent-watch", daemon=True).start()
