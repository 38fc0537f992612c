"""Files written whole or not at all: written under a temporary name beside the target, then renamed.

A rename within one folder is atomic (POSIX ``rename``): a reader, or a process stopped midway,
sees the old file or the new one, never a part. The guarantee is against the process being
stopped; it does not ``fsync`` (that protects against a power cut, and would cost more than the
run for a large record).

>>> import tempfile, pathlib
>>> folder = pathlib.Path(tempfile.mkdtemp())
>>> with atomic_path(folder / "summary.json") as partial:
...     _ = partial.write_text("{}")
>>> sorted(p.name for p in folder.iterdir())
['summary.json']
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

__all__ = ["PARTIAL_MARK", "atomic_path", "write_bytes_atomically"]

#: In the name of every file still being written (``.result.<pid>.partial.npz``): hidden, and with
#: the target's suffix, so that writers that choose a format by the suffix (figures) still can.
PARTIAL_MARK = ".partial"


def partial_name(path: Path) -> Path:
    """The temporary name :func:`atomic_path` writes ``path`` under (this process's own)."""
    return path.with_name(f".{path.stem}.{os.getpid()}{PARTIAL_MARK}{path.suffix}")


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path to write ``path``'s contents to: renamed to ``path`` when the block ends,
    removed if it raises (``path`` is then as it was)."""
    path = Path(path)
    partial = partial_name(path)
    try:
        yield partial
        os.replace(partial, path)
    except BaseException:
        with contextlib.suppress(OSError):
            partial.unlink()
        raise


def write_bytes_atomically(path: str | Path, data: bytes) -> Path:
    """``path.write_bytes(data)``, atomically."""
    path = Path(path)
    with atomic_path(path) as partial:
        partial.write_bytes(data)
    return path
