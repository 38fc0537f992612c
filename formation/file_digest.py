"""The SHA-256 of a file's content: what names a URDF wherever a checkout lives.

A study's row key (:func:`formation.study.points.scenario_hash`) and the agents'
scenario hash (:func:`formation.agents.wire.scenario_hash`) both replace each
URDF path by this digest, so that the same scenario from another folder or
host agrees and two URDFs that differ do not. A file is read once per path,
size and modification time in a process (a study names the same URDFs at
every point).
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path


def content_digest(path: str | Path) -> str | None:
    """The SHA-256 of the file's bytes, 64 hex digits, or ``None`` if it cannot be read (a missing URDF is
    its build's error to report, with its key path).

    >>> content_digest("/no/such/file.urdf") is None
    True
    """
    if not str(path):
        return None
    try:
        info = Path(path).stat()
        return _digest(str(path), info.st_size, info.st_mtime_ns)
    except OSError:
        return None


@functools.lru_cache(maxsize=256)
def _digest(path: str, size: int, mtime_ns: int) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


__all__ = ["content_digest"]
